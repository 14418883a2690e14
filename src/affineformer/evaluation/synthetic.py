"""Procedural synthetic benchmarks: nothing to download, fixed seeds, textures never used in training.

- ``synthetic`` (pose): :func:`affineformer.data.synthetic.render_pair` scenes with exact K and
  pose, fixed seed, textures of the held-out ("val") split, viewpoint change graded from easy to
  hard over the pair list.
- ``synthetic-plaza`` (pose): the same with the held-back scene family ``plaza``
  (:mod:`affineformer.data.scene_families`: buildings around an open square, sky at infinity,
  viewpoint changes up to 60 degrees, relighting, camera roll), which training never renders.
- ``synthetic-rotated`` (homography): the same with the rotation drawn uniformly over 360 degrees
  (issue 20), its own seed.
- ``synthetic-zoom`` (homography): close/far pairs, a zoom of x3-x4 in (even pairs) or out (odd
  pairs), rotation and perspective graded as usual (issue 20), its own seed.
- ``synthetic`` (homography): collages of held-out procedural textures (or the photos of
  ``data_root`` when given) warped by graded random homographies, with photometric changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UserError
from .benchmarks import Benchmark, HomographyPair, PosePair, _gray

#: Seeds of the synthetic benchmarks; training streams use other seeds and, above all, other textures.
SYNTHETIC_POSE_SEED = 150_001
SYNTHETIC_HOMOGRAPHY_SEED = 150_002
PLAZA_POSE_SEED = 150_003
ROTATED_HOMOGRAPHY_SEED = 150_005
ZOOM_HOMOGRAPHY_SEED = 150_006
#: Zoom range of ``synthetic-zoom`` (image 1 shows a 1/3-1/4 wide part of image 0, or the reverse).
ZOOM_RANGE = (3.0, 4.0)
SYNTHETIC_POSE_PAIRS = 300
SYNTHETIC_HOMOGRAPHY_PAIRS = 300
SYNTHETIC_SIZE = (512, 384)  # (W, H), multiples of 32
#: Default pair budget of the synthetic benchmarks: a few minutes per method on a laptop CPU.
SYNTHETIC_DEFAULT_MAX_PAIRS = 24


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
        family: scene family (:mod:`affineformer.data.scene_families`); "plaza" is the held-back
            one of the ``synthetic-plaza`` benchmark.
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
        family: str = "room",
    ) -> None:
        from ..data.scene_families import family as family_preset
        from ..data.textures import TextureSource

        try:
            family_preset(family)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.family = family
        if family != "room":
            self.name = f"synthetic-{family}"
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

            from ..data import scene_families, synthetic, textures

            src = inspect.getsource(synthetic) + inspect.getsource(textures)
            if self.family != "room":  # the room stream's files keep their names
                src += inspect.getsource(scene_families)
            self._renderer_hash = hashlib.sha1(src.encode("utf-8")).hexdigest()[:10]
        w, h = self.size
        fam = "" if self.family == "room" else f"_{self.family}"
        name = (
            f"synthetic_pose{fam}_{self._renderer_hash}_s{self.seed}_{w}x{h}_ss{self.supersample}_{i:04d}.npz"
        )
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
                family=self.family,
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
            name=f"{self.name}/{self.seed}/{key}",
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
        rotated: bool = False,
        zoom: bool = False,
    ) -> None:
        self.seed, self.size = int(seed), (int(size[0]), int(size[1]))
        self.rotated, self.zoom = bool(rotated), bool(zoom)
        if self.rotated and self.zoom:
            raise UserError("a synthetic homography split is rotated or zoomed, not both")
        if self.rotated:
            self.name = "synthetic-rotated"
        if self.zoom:
            self.name = "synthetic-zoom"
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
        kwargs = graded_homography_kwargs(d)
        if self.rotated:
            kwargs["max_angle"] = 180.0  # any rotation; scale and perspective stay graded
        if self.zoom:  # x3-x4 in on even pairs, out on odd ones; the smaller view stays inside the larger
            lo, hi = ZOOM_RANGE
            kwargs.update(scale=(lo, hi) if key % 2 == 0 else (1.0 / hi, 1.0 / lo), min_overlap=0.05)
            kwargs["max_translation"] = min(kwargs["max_translation"], 0.1)
        part = make_homography_pair(
            src,
            rng,
            self.size,
            crop_scale=(1.0, 1.3),
            homography=kwargs,
            photometric=photometric,
        )
        return HomographyPair(
            name=f"{self.name}/{self.seed}/{key}/{label}",
            image0=part["image0"],
            image1=part["image1"],
            H_0to1=np.asarray(part["H_0to1"], dtype=np.float64),
            info={"difficulty": d},
        )
