"""Textures for the synthetic scenes: procedural (periodic) generators, image files, and a
mip-mapped atlas with vectorised trilinear, wrap-around lookup.

Every texture is a square float32 map in [0, 1] whose side is a power of two and which tiles
seamlessly (procedural textures are periodic by construction; file textures are mirror-tiled).

Train/eval separation (``texture_split``): a procedural texture is identified by an integer seed and
a file texture by its path relative to the texture folder; :func:`affineformer.data.common.in_split`
hashes that key (sha1) and holds out the ``holdout`` fraction as "val". Training and evaluation
scenes therefore never share a texture, whatever their scene seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import UserError
from .common import find_images, in_split, read_gray

TEXTURE_SIZE = 256
_MIN_LEVEL_SIZE = 4


def _normalise(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Stretch mean +- 2 std to a random contrast window inside [0, 1] (clipped)."""
    m, sd = float(t.mean()), max(float(t.std()), 1e-6)
    lo, hi = rng.uniform(0.0, 0.3), rng.uniform(0.7, 1.0)
    return np.clip(lo + (hi - lo) * ((t - m) / (4 * sd) + 0.5), 0.0, 1.0).astype(np.float32)


def _noise_filter(n: int, beta: float, fmin: float = 1.0) -> np.ndarray:
    """``(n, n // 2 + 1)`` rfft2 amplitude ~ 1/f^(beta/2) for f >= fmin, scaled so that filtering
    unit white noise gives unit standard deviation."""
    fr = np.sqrt((np.fft.fftfreq(n) * n)[:, None] ** 2 + (np.fft.rfftfreq(n) * n)[None, :] ** 2)
    amp = np.where(fr >= fmin, np.maximum(fr, 1e-6) ** (-beta / 2), 0.0)
    w = np.full(amp.shape[1], 2.0)
    w[0] = 1.0
    if n % 2 == 0:
        w[-1] = 1.0
    return amp / np.sqrt((amp**2 * w).sum() / n**2)


def _spectral_noise(rng: np.random.Generator, n: int, amps: list[np.ndarray]) -> np.ndarray:
    """Periodic noise: one white-noise field filtered by the sum of ``amps`` (rfft2 domain)."""
    spec = np.fft.rfft2(rng.standard_normal((n, n))) * sum(amps)
    return np.fft.irfft2(spec, s=(n, n))


def _wrapped(draw, n: int) -> None:
    """Call ``draw(dx, dy)`` for the 9 periodic copies so shapes crossing a border wrap around."""
    for dy in (-n, 0, n):
        for dx in (-n, 0, n):
            draw(dx, dy)


def _strokes(rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.full((n, n), rng.uniform(0.3, 0.7), np.float32)
    for _ in range(int(rng.integers(15, 50))):
        p0 = rng.uniform(0, n, 2)
        p1 = p0 + rng.normal(0, n / 6, 2)
        val, th = float(rng.uniform(0, 1)), int(rng.integers(1, 6))

        def draw(dx, dy, p0=p0, p1=p1, val=val, th=th):
            a = (int(p0[0] + dx), int(p0[1] + dy))
            b = (int(p1[0] + dx), int(p1[1] + dy))
            cv2.line(img, a, b, val, th, cv2.LINE_AA)

        _wrapped(draw, n)
    return img


def _blobs(rng: np.random.Generator, n: int) -> np.ndarray:
    img = np.full((n, n), rng.uniform(0.2, 0.8), np.float32)
    for _ in range(int(rng.integers(10, 40))):
        c = rng.uniform(0, n, 2)
        ax = rng.uniform(n / 40, n / 6, 2)
        ang, val = float(rng.uniform(0, 180)), float(rng.uniform(0, 1))

        def draw(dx, dy, c=c, ax=ax, ang=ang, val=val):
            cv2.ellipse(
                img,
                (int(c[0] + dx), int(c[1] + dy)),
                (int(ax[0]), int(ax[1])),
                ang,
                0,
                360,
                val,
                -1,
                cv2.LINE_AA,
            )

        _wrapped(draw, n)
    return img


def _checker(rng: np.random.Generator, n: int) -> np.ndarray:
    period = int(rng.choice([16, 32, 64]))
    y, x = np.mgrid[0:n, 0:n]
    return (((x // period) + (y // period)) % 2).astype(np.float32)


def _gradient(rng: np.random.Generator, n: int) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n] / n
    t = np.zeros((n, n))
    for _ in range(3):
        kx, ky = rng.integers(-3, 4, 2)
        t += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * (kx * x + ky * y) + rng.uniform(0, 2 * np.pi))
    return t.astype(np.float32)


def procedural_texture(seed: int, size: int = TEXTURE_SIZE) -> np.ndarray:
    """Periodic ``(size, size)`` float32 texture in [0, 1] determined by ``seed``: a random mixture
    of multi-scale noise, checkers, strokes, blobs and smooth gradients, plus fine grain."""
    rng = np.random.default_rng([7919, int(seed)])
    kinds = ["noise", "checker", "strokes", "blobs", "gradient"]
    picks = rng.choice(len(kinds), size=int(rng.integers(1, 4)), replace=False)
    t = np.zeros((size, size), np.float32)
    amps = [rng.uniform(0.1, 0.4) * _noise_filter(size, 1.0, fmin=size / 16)]  # fine grain
    for k in picks:
        kind = kinds[int(k)]
        if kind == "noise":
            amps.append(rng.uniform(0.4, 1.0) * _noise_filter(size, rng.uniform(1.5, 3.0)))
            continue
        if kind == "checker":
            layer = _checker(rng, size)
        elif kind == "strokes":
            layer = _strokes(rng, size)
        elif kind == "blobs":
            layer = _blobs(rng, size)
        else:
            layer = _gradient(rng, size)
        layer = (layer - layer.mean()) / max(float(layer.std()), 1e-6)
        t += rng.uniform(0.4, 1.0) * layer
    return _normalise(t + _spectral_noise(rng, size, amps), rng)


def file_texture(path: str | Path, size: int = TEXTURE_SIZE) -> np.ndarray:
    """Square crop of an image file, resized to ``size // 2`` and mirror-tiled to a seamless
    ``(size, size)`` texture."""
    img = read_gray(path)
    h, w = img.shape
    s = min(h, w)
    img = img[(h - s) // 2 : (h - s) // 2 + s, (w - s) // 2 : (w - s) // 2 + s]
    half = cv2.resize(img, (size // 2, size // 2), interpolation=cv2.INTER_AREA)
    top = np.concatenate([half, half[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([top, top[::-1]], axis=0), dtype=np.float32)


class TextureSource:
    """Draws textures for scenes: from image files under ``folder`` (or a list of image files, or a
    ``.txt`` file listing them relative to its folder; lists are split by file name) or
    procedurally, restricted to ``split`` ("train", "val", "all") with a
    ``holdout`` fraction held out for "val".

    Keeps a small per-instance cache of generated textures (``cache_size`` entries).
    """

    def __init__(
        self,
        folder: str | Path | Sequence[str | Path] | None = None,
        split: str = "train",
        holdout: float = 0.2,
        size: int = TEXTURE_SIZE,
        cache_size: int = 256,
    ) -> None:
        if not 0.0 <= holdout <= 1.0:
            raise UserError(f"holdout must lie in [0, 1], got {holdout}")
        self.split, self.holdout, self.size, self.cache_size = split, holdout, size, cache_size
        in_split("probe", split, holdout)  # validates the split name
        self.files: list[Path] | None = None
        if isinstance(folder, str | Path) and str(folder).endswith(".txt"):
            # a list file (e.g. the photo manifest's train-permissive.txt): paths relative to its folder
            lst = Path(folder).expanduser()
            if not lst.is_file():
                raise UserError(f"texture list not found: {lst}")
            names = [ln.strip() for ln in lst.read_text().splitlines() if ln.strip()]
            folder = [lst.parent / n for n in names if not Path(n).stem.endswith("_mask")]
        if isinstance(folder, list | tuple):  # explicit list of image files, split by file name
            self.files = [Path(p) for p in folder if in_split(Path(p).name, split, holdout)]
            missing = [p for p in self.files if not p.is_file()]
            if missing:
                raise UserError(f"texture image not found: {missing[0]}")
            if not self.files:
                raise UserError(f"no texture images for split {split!r} in the given list")
        elif folder is not None:
            root = Path(folder)
            self.files = [
                p for p in find_images(root) if in_split(p.relative_to(root).as_posix(), split, holdout)
            ]
            if not self.files:
                raise UserError(f"no texture images for split {split!r} under {root}")
        elif (split == "val" and holdout == 0.0) or (split == "train" and holdout == 1.0):
            raise UserError(f"split {split!r} is empty with holdout {holdout}")
        self._cache: dict[str, np.ndarray] = {}

    def draw_keys(self, rng: np.random.Generator, n: int) -> list[str]:
        """``n`` texture keys of this split (``"proc:<seed>"`` or ``"file:<index>"``)."""
        if self.files is not None:
            return [f"file:{int(i)}" for i in rng.integers(0, len(self.files), n)]
        keys = []
        while len(keys) < n:
            seed = int(rng.integers(0, 2**31 - 1))
            if in_split(f"texture-{seed}", self.split, self.holdout):
                keys.append(f"proc:{seed}")
        return keys

    def get(self, key: str) -> np.ndarray:
        """The texture of ``key`` (cached)."""
        if key not in self._cache:
            kind, val = key.split(":", 1)
            if kind == "proc":
                tex = procedural_texture(int(val), self.size)
            else:
                assert self.files is not None
                tex = file_texture(self.files[int(val)], self.size)
            if len(self._cache) >= self.cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = tex
        return self._cache[key]


@dataclass(frozen=True)
class TextureAtlas:
    """All mip levels of a list of square power-of-two textures, flattened into one array.

    ``offset[t, l]`` and ``side[t, l]`` locate level ``l`` of texture ``t``; ``levels[t]`` is the
    number of levels of texture ``t``. Level ``l`` is the 2x2 box average of level ``l - 1``, so its
    texel ``i`` is centred at level-0 texel ``(i + 0.5) * 2**l - 0.5``.
    """

    data: np.ndarray
    offset: np.ndarray
    side: np.ndarray
    levels: np.ndarray

    @staticmethod
    def build(textures: Sequence[np.ndarray]) -> TextureAtlas:
        chunks, offsets, sides, levels = [], [], [], []
        max_levels = max(int(np.log2(t.shape[0])) - int(np.log2(_MIN_LEVEL_SIZE)) + 1 for t in textures)
        pos = 0
        for tex in textures:
            n = tex.shape[0]
            if tex.shape != (n, n) or n & (n - 1) or n < _MIN_LEVEL_SIZE:
                raise ValueError(f"texture must be square with a power-of-two side, got {tex.shape}")
            off, sid = np.zeros(max_levels, np.int64), np.ones(max_levels, np.int64)
            level = np.asarray(tex, np.float32)
            lcount = 0
            while True:
                off[lcount], sid[lcount] = pos, level.shape[0]
                chunks.append(level.ravel())
                pos += level.size
                lcount += 1
                if level.shape[0] <= _MIN_LEVEL_SIZE:
                    break
                level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])
            off[lcount:], sid[lcount:] = off[lcount - 1], sid[lcount - 1]
            offsets.append(off)
            sides.append(sid)
            levels.append(lcount)
        return TextureAtlas(np.concatenate(chunks), np.stack(offsets), np.stack(sides), np.asarray(levels))

    def _bilinear(self, tex: np.ndarray, lvl: np.ndarray, x0: np.ndarray, y0: np.ndarray) -> np.ndarray:
        side = self.side[tex, lvl]
        off = self.offset[tex, lvl]
        f = np.ldexp(1.0, -lvl)  # 2**-l
        x = (x0 + 0.5) * f - 0.5
        y = (y0 + 0.5) * f - 0.5
        ix, iy = np.floor(x), np.floor(y)
        fx, fy = x - ix, y - iy
        ix = ix.astype(np.int64) % side
        iy = iy.astype(np.int64) % side
        ix1, iy1 = (ix + 1) % side, (iy + 1) % side
        d = self.data
        top = d[off + iy * side + ix] * (1 - fx) + d[off + iy * side + ix1] * fx
        bot = d[off + iy1 * side + ix] * (1 - fx) + d[off + iy1 * side + ix1] * fx
        return top * (1 - fy) + bot * fy

    def sample(self, tex: np.ndarray, x0: np.ndarray, y0: np.ndarray, level: np.ndarray) -> np.ndarray:
        """Trilinear, wrap-around lookup.

        Args:
            tex: ``(N,)`` texture indices; x0, y0: ``(N,)`` level-0 texel coordinates (texel centres
                at integers); level: ``(N,)`` continuous mip level (clipped to the valid range).
        Returns:
            ``(N,)`` values.
        """
        top = self.levels[tex] - 1
        level = np.clip(level, 0.0, top)
        l0 = np.floor(level).astype(np.int64)
        l1 = np.minimum(l0 + 1, top)
        w = level - l0
        return self._bilinear(tex, l0, x0, y0) * (1 - w) + self._bilinear(tex, l1, x0, y0) * w
