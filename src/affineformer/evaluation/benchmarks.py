"""Evaluation benchmarks: pair lists, resizing and ground truth, one pair at a time.

Pose benchmarks yield :class:`PosePair`, homography benchmarks :class:`HomographyPair`. A pair holds
the grayscale images exactly as every method sees them, and the ground truth in the frame in which
the protocol evaluates (``docs/conventions.md`` pixel convention throughout):

- ``megadepth-1500``: the five LoFTR test scene-info files, longest side resized to 1152, each side
  floored to a multiple of 8; matches are mapped back to original pixels,
  ``x = (x' + 0.5) * s - 0.5`` (the map of ``cv2.resize``), and evaluated with the original K.
  No square padding: it only serves batching upstream, and the model pads itself.
- ``scannet-1500``: ``test.npz`` + ``intrinsics.npz``, images resized to 640x480, evaluated there.
- ``hpatches``: ``<seq>/1.ppm .. 6.ppm`` and ``H_1_2 .. H_1_6``, short side resized to 480 and the
  homographies re-expressed in the resized frames; the 8 large sequences are dropped (540 pairs).
- ``synthetic`` (pose): :func:`affineformer.data.synthetic.render_pair` scenes with exact K and
  pose, fixed seed, textures of the held-out ("val") split, viewpoint change graded from easy to
  hard over the pair list.
- ``synthetic`` (homography): collages of held-out procedural textures (or the photos of
  ``data_root`` when given) warped by graded random homographies, with photometric changes.

``max_pairs`` keeps that many pairs evenly spread over the list, so a short run still covers every
scene and difficulty.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserError

POSE_BENCHMARKS = ("megadepth-1500", "scannet-1500", "synthetic")
HOMOGRAPHY_BENCHMARKS = ("hpatches", "synthetic")

MEGADEPTH_1500_SCENES = ("0015_0.1_0.3", "0015_0.3_0.5", "0022_0.1_0.3", "0022_0.3_0.5", "0022_0.5_0.7")
HPATCHES_DROPPED = (
    "i_contruction",
    "i_crownnight",
    "i_dc",
    "i_pencils",
    "i_whitebuilding",
    "v_artisans",
    "v_astronautis",
    "v_talent",
)
#: Seeds of the synthetic benchmarks; training streams use other seeds and, above all, other textures.
SYNTHETIC_POSE_SEED = 150_001
SYNTHETIC_HOMOGRAPHY_SEED = 150_002
SYNTHETIC_POSE_PAIRS = 300
SYNTHETIC_HOMOGRAPHY_PAIRS = 300
SYNTHETIC_SIZE = (512, 384)  # (W, H), multiples of 32
#: Default pair budget of the synthetic benchmarks: a few minutes per method on a laptop CPU.
SYNTHETIC_DEFAULT_MAX_PAIRS = 24


@dataclass
class PosePair:
    """One relative-pose pair.

    ``image0/1``: ``(H, W)`` float32 in [0, 1], what methods see. ``scale0/1``: ``(sx, sy)``
    evaluation-frame pixels per image pixel (1 when evaluated in the image frame). ``K0/1``
    ``(3, 3)`` in the evaluation frame; ``T_0to1`` ``(4, 4)`` world-to-camera relative pose.
    """

    name: str
    image0: np.ndarray
    image1: np.ndarray
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray
    scale0: np.ndarray = field(default_factory=lambda: np.ones(2))
    scale1: np.ndarray = field(default_factory=lambda: np.ones(2))
    info: dict = field(default_factory=dict)

    def to_eval_frame(self, keypoints0: np.ndarray, keypoints1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map image pixels to evaluation-frame pixels: ``x = (x' + 0.5) * s - 0.5``."""
        return (
            (np.asarray(keypoints0, dtype=np.float64) + 0.5) * self.scale0 - 0.5,
            (np.asarray(keypoints1, dtype=np.float64) + 0.5) * self.scale1 - 0.5,
        )


@dataclass
class HomographyPair:
    """One homography pair: images as methods see them and ``H_0to1`` ``(3, 3)`` between their
    pixels; the corner error uses the size of ``image0``."""

    name: str
    image0: np.ndarray
    image1: np.ndarray
    H_0to1: np.ndarray
    info: dict = field(default_factory=dict)


class Benchmark:
    """A list of pairs loaded lazily: ``len(b)``, ``b[i]`` and iteration."""

    name: str = ""
    task: str = ""

    def __init__(self, keys: Sequence, max_pairs: int | None = None) -> None:
        self.keys = list(subsample(list(keys), max_pairs))
        self.total = len(keys)

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int):
        return self.load(self.keys[i])

    def __iter__(self) -> Iterator:
        for k in self.keys:
            yield self.load(k)

    def load(self, key):  # pragma: no cover - overridden
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.name} ({self.task}): {len(self)} of {self.total} pairs"


def subsample(items: list, max_pairs: int | None) -> list:
    """``max_pairs`` items evenly spread over ``items`` (all when None or larger)."""
    if max_pairs is None or max_pairs >= len(items):
        return items
    if max_pairs < 1:
        raise UserError(f"--max-pairs must be at least 1, got {max_pairs}")
    idx = np.unique(np.round(np.linspace(0, len(items) - 1, max_pairs)).astype(np.int64))
    return [items[i] for i in idx]


def resize_scale_matrix(sx: float, sy: float) -> np.ndarray:
    """``(3, 3)`` map from resized pixels to original pixels for ``(sx, sy)`` original pixels per
    resized pixel: ``x = (x' + 0.5) * sx - 0.5``."""
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def _gray(sample_image) -> np.ndarray:
    """``(1, H, W)`` tensor or ``(H, W)`` array -> ``(H, W)`` float32 NumPy."""
    a = sample_image.numpy() if hasattr(sample_image, "numpy") else np.asarray(sample_image)
    return np.ascontiguousarray(a.reshape(a.shape[-2:]), dtype=np.float32)


# ----------------------------------------------------------------------------- MegaDepth-1500


def _find_first(root: Path, candidates: Sequence[str]) -> Path | None:
    for c in candidates:
        if (root / c).exists():
            return root / c
    return None


class MegaDepth1500(Benchmark):
    """MegaDepth-1500 (see the module docstring).

    Args:
        data_root: image root; the scene infos' ``image_paths`` are relative to it.
        scene_info: a scene-info ``.npz`` or a folder of them (default: the first of
            ``megadepth_test_1500_scene_info/``, ``scene_info/``, ``index/scene_info_val_1500/`` under
            ``data_root``). In a folder, the five test files are used when present, else every ``.npz``.
        resize: longest side (1152), ``df``: divisibility of each side (8).
    """

    name, task = "megadepth-1500", "pose"

    def __init__(
        self,
        data_root: str | Path,
        scene_info: str | Path | None = None,
        resize: int = 1152,
        df: int = 8,
        max_pairs: int | None = None,
    ) -> None:
        from ..data.megadepth import MegaDepthDataset

        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"MegaDepth-1500 data root not found: {root}")
        if scene_info is None:
            found = _find_first(
                root, ("megadepth_test_1500_scene_info", "scene_info", "index/scene_info_val_1500")
            )
            if found is None:
                raise UserError(f"no scene-info folder under {root}; pass --pairs DIR_OR_NPZ")
            scene_info = found
        info_path = Path(scene_info)
        if info_path.is_dir():
            wanted = [info_path / f"{s}.npz" for s in MEGADEPTH_1500_SCENES]
            files = [p for p in wanted if p.is_file()] or sorted(info_path.glob("*.npz"))
            if not files:
                raise UserError(f"no scene-info .npz files in {info_path}")
        else:
            files = [info_path]
        self.dataset = MegaDepthDataset(
            root, [str(p) for p in files], img_resize=resize, df=df, img_padding=False, load_depth=False
        )
        keys, seen = [], set()
        for idx, (s, k) in enumerate(self.dataset.items):  # drop duplicate pairs (same two images)
            info = self.dataset.scenes[s]
            i, j = (int(v) for v in info.pairs[k])
            pair = (info.name, str(info.image_paths[i]), str(info.image_paths[j]))
            if pair not in seen:
                seen.add(pair)
                keys.append(idx)
        super().__init__(keys, max_pairs)

    def load(self, key: int) -> PosePair:
        s = self.dataset[key]
        sc0, sc1 = s["scale0"].numpy().astype(np.float64), s["scale1"].numpy().astype(np.float64)
        K0 = resize_scale_matrix(*sc0) @ s["K0"].numpy().astype(np.float64)
        K1 = resize_scale_matrix(*sc1) @ s["K1"].numpy().astype(np.float64)
        return PosePair(
            name=" ".join(s["pair_names"]),
            image0=_gray(s["image0"]),
            image1=_gray(s["image1"]),
            K0=K0,
            K1=K1,
            T_0to1=s["T_0to1"].numpy().astype(np.float64),
            scale0=sc0,
            scale1=sc1,
        )


# ----------------------------------------------------------------------------- ScanNet-1500


class ScanNet1500(Benchmark):
    """ScanNet-1500 (see the module docstring).

    Args:
        data_root: folder of the ``scene%04d_%02d`` folders.
        pairs: ``test.npz`` (default: ``data_root/test.npz`` or ``data_root/scannet_test_1500/test.npz``);
            ``intrinsics.npz`` is read beside it (or from ``data_root``).
    """

    name, task = "scannet-1500", "pose"

    def __init__(
        self, data_root: str | Path, pairs: str | Path | None = None, max_pairs: int | None = None
    ) -> None:
        from ..data.scannet import ScanNetDataset

        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"ScanNet-1500 data root not found: {root}")
        index = (
            Path(pairs)
            if pairs is not None
            else _find_first(root, ("test.npz", "scannet_test_1500/test.npz"))
        )
        if index is None or not index.is_file():
            raise UserError(f"ScanNet-1500 test.npz not found under {root}; pass --pairs FILE")
        intr = _find_first(index.parent, ("intrinsics.npz",)) or _find_first(root, ("intrinsics.npz",))
        if intr is None:
            raise UserError(f"intrinsics.npz not found beside {index} nor in {root}")
        self.dataset = ScanNetDataset(root, str(index), intrinsics=str(intr), load_depth=False)
        rows = [tuple(int(v) for v in r) for r in self.dataset.names]
        first = {}
        for i, r in enumerate(rows):
            first.setdefault(r, i)
        super().__init__(sorted(first.values()), max_pairs)

    def load(self, key: int) -> PosePair:
        s = self.dataset[key]
        return PosePair(
            name=" ".join(s["pair_names"]),
            image0=_gray(s["image0"]),
            image1=_gray(s["image1"]),
            K0=s["K0"].numpy().astype(np.float64),
            K1=s["K1"].numpy().astype(np.float64),
            T_0to1=s["T_0to1"].numpy().astype(np.float64),
        )


# ----------------------------------------------------------------------------- HPatches


def read_homography_file(path: Path) -> np.ndarray:
    """3x3 homography text file (whitespace separated) -> float64 array; UserError if malformed."""
    try:
        H = np.loadtxt(path, dtype=np.float64).reshape(3, 3)
    except (OSError, ValueError) as exc:
        raise UserError(f"bad homography file {path}: {exc}") from exc
    if not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        raise UserError(f"degenerate homography in {path}")
    return H


class HPatches(Benchmark):
    """HPatches sequences (see the module docstring); ``short_side`` 480 (None: original size)."""

    name, task = "hpatches", "homography"

    def __init__(
        self,
        data_root: str | Path,
        short_side: int | None = 480,
        max_pairs: int | None = None,
        drop: Sequence[str] = HPATCHES_DROPPED,
    ) -> None:
        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"HPatches folder not found: {root}")
        seqs = sorted(
            p for p in root.iterdir() if p.is_dir() and (p / "1.ppm").is_file() and p.name not in drop
        )
        if not seqs:
            raise UserError(f"no HPatches sequences (<seq>/1.ppm) under {root}")
        keys = [
            (seq, k)
            for seq in seqs
            for k in range(2, 7)
            if (seq / f"{k}.ppm").is_file() and (seq / f"H_1_{k}").is_file()
        ]
        self.short_side = short_side
        super().__init__(keys, max_pairs)

    def _read(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        from ..data.common import read_gray, resize_image

        img = read_gray(path)
        h, w = img.shape
        if self.short_side is None:
            return img, np.eye(3)
        r = self.short_side / min(h, w)
        size = (int(round(w * r)), int(round(h * r)))
        return resize_image(img, size), resize_scale_matrix(w / size[0], h / size[1])

    def load(self, key) -> HomographyPair:
        seq, k = key
        img0, S0 = self._read(seq / "1.ppm")
        img1, S1 = self._read(seq / f"{k}.ppm")
        H = np.linalg.inv(S1) @ read_homography_file(seq / f"H_1_{k}") @ S0
        return HomographyPair(
            name=f"{seq.name}/1-{k}",
            image0=img0,
            image1=img1,
            H_0to1=H / H[2, 2],
            info={"illumination": seq.name.startswith("i_")},
        )


# ----------------------------------------------------------------------------- synthetic


def image_files(data_root: str | Path) -> list[Path]:
    """Images of a folder (recursive) or of a ``.txt`` list of paths relative to the list's folder
    (e.g. the photo manifest's ``heldout.txt``); files named ``*_mask.*`` are skipped."""
    from ..data.common import find_images

    root = Path(data_root).expanduser()
    if root.suffix == ".txt":
        if not root.is_file():
            raise UserError(f"image list not found: {root}")
        names = [ln.strip() for ln in root.read_text().splitlines() if ln.strip()]
        files = [root.parent / n for n in names]
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise UserError(f"{len(missing)} image(s) of {root} are missing, e.g. {missing[0]}")
    else:
        files = find_images(root)
    files = [f for f in files if not f.stem.endswith("_mask")]
    if not files:
        raise UserError(f"no images under {data_root}")
    return files


def synthetic_difficulties(n: int) -> np.ndarray:
    """Graded difficulty of the ``n`` synthetic pairs: 0.05 (easy) to 1.0 (hard), in list order."""
    return np.linspace(0.05, 1.0, n)


class SyntheticPose(Benchmark):
    """Rendered 3D scenes with exact poses (see the module docstring).

    Args:
        num_pairs: size of the benchmark (300); ``max_pairs`` then picks evenly among them.
        seed: scene stream (fixed default).
        size: ``(W, H)``; supersample: rays per pixel per axis.
        cache_dir: optional folder where rendered pairs are stored (``.npz``, written atomically)
            and reused by later runs.
    """

    name, task = "synthetic", "pose"

    def __init__(
        self,
        num_pairs: int = SYNTHETIC_POSE_PAIRS,
        seed: int = SYNTHETIC_POSE_SEED,
        size: tuple[int, int] = SYNTHETIC_SIZE,
        supersample: int = 2,
        max_pairs: int | None = None,
        cache_dir: str | Path | None = None,
    ) -> None:
        from ..data.textures import TextureSource

        self.seed, self.size, self.supersample = int(seed), (int(size[0]), int(size[1])), int(supersample)
        self.difficulty = synthetic_difficulties(num_pairs)
        self.textures = TextureSource(split="val")
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self._renderer_hash: str | None = None
        super().__init__(list(range(num_pairs)), max_pairs)

    def _cache_path(self, i: int) -> Path | None:
        """Cache file of pair ``i``, keyed by seed, size, supersampling and the renderer's source
        (so that a changed renderer never serves stale pairs)."""
        if self.cache_dir is None:
            return None
        if self._renderer_hash is None:
            import hashlib
            import inspect

            from ..data import synthetic, textures

            src = inspect.getsource(synthetic) + inspect.getsource(textures)
            self._renderer_hash = hashlib.sha1(src.encode("utf-8")).hexdigest()[:10]
        w, h = self.size
        name = f"synthetic_pose_{self._renderer_hash}_s{self.seed}_{w}x{h}_ss{self.supersample}_{i:04d}.npz"
        return self.cache_dir / name

    def load(self, key: int) -> PosePair:
        path = self._cache_path(key)
        if path is not None and path.is_file():
            z = np.load(path)
            parts = {k: z[k] for k in ("image0", "image1", "K0", "K1", "T_0to1")}
        else:
            from ..data.synthetic import render_pair

            s = render_pair(
                self.seed,
                key,
                self.size[0],
                self.size[1],
                difficulty=float(self.difficulty[key]),
                textures=self.textures,
                supersample=self.supersample,
            )
            parts = {
                "image0": _gray(s["image0"]),
                "image1": _gray(s["image1"]),
                "K0": s["K0"].numpy().astype(np.float64),
                "K1": s["K1"].numpy().astype(np.float64),
                "T_0to1": s["T_0to1"].numpy().astype(np.float64),
            }
            if path is not None:
                from .io import atomic_save_npz

                atomic_save_npz(path, **parts)
        return PosePair(
            name=f"synthetic/{self.seed}/{key}",
            image0=parts["image0"].astype(np.float32),
            image1=parts["image1"].astype(np.float32),
            K0=parts["K0"],
            K1=parts["K1"],
            T_0to1=parts["T_0to1"],
            info={"difficulty": float(self.difficulty[key])},
        )


def texture_collage(rng: np.random.Generator, size: tuple[int, int] = (1024, 768)) -> np.ndarray:
    """A ``(H, W)`` float32 source image built from held-out ("val") procedural textures: a tiled
    background and 6-12 random polygons, each filled with another texture at a random scale."""
    import cv2

    from ..data.textures import TextureSource

    src = TextureSource(split="val", size=512)
    keys = src.draw_keys(rng, 13)
    W, H = size

    def layer(key: str) -> np.ndarray:
        tex = src.get(key)
        f = rng.uniform(0.6, 1.6)
        tex = cv2.resize(
            tex, (max(8, int(512 * f)),) * 2, interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
        )
        reps = (H // tex.shape[0] + 2, W // tex.shape[1] + 2)
        tiled = np.tile(tex, reps)
        oy, ox = rng.integers(0, tex.shape[0]), rng.integers(0, tex.shape[1])
        return tiled[oy : oy + H, ox : ox + W]

    img = layer(keys[0]).copy()
    for key in keys[1 : 1 + int(rng.integers(6, 13))]:
        c = rng.uniform([0, 0], [W, H])
        r = rng.uniform(0.08, 0.3) * min(W, H)
        n = int(rng.integers(3, 9))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        pts = np.stack(
            [
                c[0] + r * rng.uniform(0.5, 1.5, n) * np.cos(ang),
                c[1] + r * rng.uniform(0.5, 1.5, n) * np.sin(ang),
            ],
            1,
        )
        mask = np.zeros((H, W), np.uint8)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1)
        img = np.where(mask > 0, layer(key), img)
    return np.ascontiguousarray(img, dtype=np.float32)


def graded_homography_kwargs(d: float) -> dict:
    """Keyword arguments of :func:`affineformer.data.homography.sample_homography` at difficulty ``d``
    in [0, 1]: rotation up to 5-45 degrees, scale change up to x1.1-x2, perspective 0.02-0.3."""
    s = 1.1 + 0.9 * d
    return {
        "max_angle": 5.0 + 40.0 * d,
        "scale": (1.0 / s, s),
        "max_perspective": 0.02 + 0.28 * d,
        "max_translation": 0.05 + 0.15 * d,
        "min_overlap": 0.5 - 0.2 * d,
    }


class SyntheticHomography(Benchmark):
    """Graded random homographies of held-out texture collages or of the photos in ``data_root``
    (see the module docstring); views are ``size`` (512x384) with independent photometric changes."""

    name, task = "synthetic", "homography"

    def __init__(
        self,
        num_pairs: int = SYNTHETIC_HOMOGRAPHY_PAIRS,
        seed: int = SYNTHETIC_HOMOGRAPHY_SEED,
        size: tuple[int, int] = SYNTHETIC_SIZE,
        data_root: str | Path | None = None,
        max_pairs: int | None = None,
    ) -> None:
        self.seed, self.size = int(seed), (int(size[0]), int(size[1]))
        self.difficulty = synthetic_difficulties(num_pairs)
        self.files: list[Path] | None = None
        if data_root is not None:
            self.files = image_files(data_root)
        super().__init__(list(range(num_pairs)), max_pairs)

    def load(self, key: int) -> HomographyPair:
        from ..data.augment import PhotometricConfig
        from ..data.common import read_gray
        from ..data.homography import make_homography_pair

        rng = np.random.default_rng([self.seed, key])
        d = float(self.difficulty[key])
        if self.files is not None:
            path = self.files[key % len(self.files)]
            src, label = read_gray(path), path.name
        else:
            src, label = texture_collage(rng), "collage"
        photometric = PhotometricConfig(p_motion_blur=0.0, p_jpeg=0.0)
        part = make_homography_pair(
            src,
            rng,
            self.size,
            crop_scale=(1.0, 1.3),
            homography=graded_homography_kwargs(d),
            photometric=photometric,
        )
        return HomographyPair(
            name=f"synthetic/{self.seed}/{key}/{label}",
            image0=part["image0"],
            image1=part["image1"],
            H_0to1=np.asarray(part["H_0to1"], dtype=np.float64),
            info={"difficulty": d},
        )


# ----------------------------------------------------------------------------- factory


def build_benchmark(
    task: str,
    name: str,
    data_root: str | Path | None = None,
    max_pairs: int | None = None,
    pairs: str | Path | None = None,
    cache_dir: str | Path | None = None,
) -> Benchmark:
    """Benchmark ``name`` for ``task`` ("pose" or "homography"); UserError for unknown names or a
    missing ``data_root`` where one is needed. ``pairs``: pair-list file/folder (MegaDepth, ScanNet)."""
    name = name.lower()
    if task == "pose":
        if name == "megadepth-1500":
            if data_root is None:
                raise UserError("megadepth-1500 needs --data-root")
            return MegaDepth1500(data_root, scene_info=pairs, max_pairs=max_pairs)
        if name == "scannet-1500":
            if data_root is None:
                raise UserError("scannet-1500 needs --data-root")
            return ScanNet1500(data_root, pairs=pairs, max_pairs=max_pairs)
        if name == "synthetic":
            return SyntheticPose(max_pairs=max_pairs, cache_dir=cache_dir)
        raise UserError(f"unknown pose benchmark {name!r}; expected one of {', '.join(POSE_BENCHMARKS)}")
    if task == "homography":
        if name == "hpatches":
            if data_root is None:
                raise UserError("hpatches needs --data-root (the folder of the sequences)")
            return HPatches(data_root, max_pairs=max_pairs)
        if name == "synthetic":
            return SyntheticHomography(data_root=data_root, max_pairs=max_pairs)
        raise UserError(
            f"unknown homography benchmark {name!r}; expected one of {', '.join(HOMOGRAPHY_BENCHMARKS)}"
        )
    raise UserError(f"unknown task {task!r}")
