"""Synthetic homography pairs from any folder of images.

View 0 is a random crop of a source image resized to the training size; view 1 is the same source
seen through a random homography ``H_0to1`` of view 0 (pixel-centre convention of
``docs/conventions.md``: ``p1 ~ H_0to1 @ (x0, y0, 1)``). Both views then get independent
photometric changes (:mod:`affineformer.data.augment`). ``mask1`` marks the pixels of view 1 whose
content comes from inside the source image; ``mask0`` is all true.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import UserError
from ..geometry import apply_homography
from .augment import PhotometricConfig, photometric_augment, resolve_photometric
from .common import f32, find_images, image_tensor, in_split, read_gray


def _grid_points(width: int, height: int, n: int = 16) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(0, width - 1, n), np.linspace(0, height - 1, n))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def _corners(width: int, height: int) -> np.ndarray:
    return np.array([[-0.5, -0.5], [width - 0.5, -0.5], [width - 0.5, height - 0.5], [-0.5, height - 0.5]])


def _inside(pts: np.ndarray, width: int, height: int) -> np.ndarray:
    return (pts[:, 0] >= -0.5) & (pts[:, 0] < width - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] < height - 0.5)


def homography_overlap(H: np.ndarray, width: int, height: int) -> float:
    """min over both directions of the fraction of a view's grid points that land inside the other
    view (both views ``width x height``); 0 when the map folds (``w <= 0`` at a corner)."""
    Hinv = np.linalg.inv(H)
    c = _corners(width, height)
    if (apply_homography(H, c)[1] <= 0).any() or (apply_homography(Hinv, c)[1] <= 0).any():
        return 0.0
    g = _grid_points(width, height)
    fwd = _inside(apply_homography(H, g)[0], width, height).mean()
    bwd = _inside(apply_homography(Hinv, g)[0], width, height).mean()
    return float(min(fwd, bwd))


def sample_homography(
    rng: np.random.Generator,
    width: int,
    height: int,
    max_angle: float = 30.0,
    scale: tuple[float, float] = (0.7, 1.4),
    max_perspective: float = 0.2,
    max_translation: float = 0.2,
    min_overlap: float = 0.4,
    max_tries: int = 100,
) -> np.ndarray:
    """Random homography between two ``width x height`` views, in pixels (pixel-centre convention).

    Built about the image centre ``c = ((W-1)/2, (H-1)/2)`` in units ``s = max(W, H) / 2``:
    ``H = N^-1 T R S P N`` with ``P`` a projective term (``w = 1 + px qx + py qy``,
    ``|px|, |py| <= max_perspective``), ``S`` an isotropic scale (log-uniform in ``scale``; >1 zooms
    in), ``R`` a rotation in ``[-max_angle, max_angle]`` degrees and ``T`` a translation up to
    ``max_translation`` of ``s`` per axis. Draws are repeated until both views see at least
    ``min_overlap`` of each other (:func:`homography_overlap`); after ``max_tries`` the ranges are
    halved and sampling restarts (identity as the last resort).

    Returns:
        ``(3, 3)`` float64 ``H_0to1`` mapping view-0 pixels to view-1 pixels.
    """
    s = max(width, height) / 2.0
    N = np.array([[1 / s, 0, -(width - 1) / 2 / s], [0, 1 / s, -(height - 1) / 2 / s], [0, 0, 1]])
    Ninv = np.linalg.inv(N)
    shrink = 1.0
    for _ in range(4):
        for _ in range(max_tries):
            a = math.radians(rng.uniform(-max_angle, max_angle) * shrink)
            lo, hi = math.log(scale[0]) * shrink, math.log(scale[1]) * shrink
            sc = math.exp(rng.uniform(lo, hi))
            px, py = rng.uniform(-max_perspective, max_perspective, 2) * shrink
            tx, ty = rng.uniform(-max_translation, max_translation, 2) * shrink
            P = np.array([[1, 0, 0], [0, 1, 0], [px, py, 1.0]])
            RS = np.array(
                [
                    [sc * math.cos(a), -sc * math.sin(a), tx],
                    [sc * math.sin(a), sc * math.cos(a), ty],
                    [0, 0, 1.0],
                ]
            )
            H = Ninv @ RS @ P @ N
            H /= H[2, 2]
            if homography_overlap(H, width, height) >= min_overlap:
                return H
        shrink *= 0.5
    return np.eye(3)


def _source_pixels_per_view_pixel(M: np.ndarray, width: int, height: int) -> float:
    """Local scale of the view -> source map ``inv(M)`` at the view centre (sqrt |det J|)."""
    Minv = np.linalg.inv(M)
    c = np.array([[(width - 1) / 2, (height - 1) / 2]])
    d = 1.0
    p = apply_homography(Minv, np.concatenate([c, c + [d, 0], c + [0, d]]))[0]
    J = np.stack([p[1] - p[0], p[2] - p[0]], axis=1) / d
    return float(math.sqrt(abs(np.linalg.det(J))))


def warp_view(src: np.ndarray, M: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Render the view ``p_view ~ M @ p_src`` of ``(h, w)`` ``src`` at ``width x height``.

    When the view shrinks the source (more than 1.25 source pixels per view pixel at the centre),
    the source is area-downsampled first so the bilinear warp does not alias.
    Returns the view ``(height, width)`` float32 and its mask of pixels inside the source.
    """
    h, w = src.shape
    f = _source_pixels_per_view_pixel(M, width, height)
    img, Md = src, M
    if f > 1.25:
        wd, hd = max(1, int(round(w / f))), max(1, int(round(h / f)))
        dx, dy = w / wd, h / hd
        D = np.array([[1 / dx, 0, 0.5 / dx - 0.5], [0, 1 / dy, 0.5 / dy - 0.5], [0, 0, 1.0]])
        img = cv2.resize(src, (wd, hd), interpolation=cv2.INTER_AREA)
        Md = M @ np.linalg.inv(D)
    view = cv2.warpPerspective(
        img, Md, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0
    )
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    p, wh = apply_homography(np.linalg.inv(M), np.stack([xs.ravel(), ys.ravel()], axis=1))
    ok = (wh > 0) & (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)
    return view.astype(np.float32), ok.reshape(height, width)


def make_homography_pair(
    src: np.ndarray,
    rng: np.random.Generator,
    size: tuple[int, int] = (640, 480),
    crop_scale: tuple[float, float] = (1.0, 2.0),
    homography: dict | None = None,
    photometric: PhotometricConfig | None = None,
) -> dict:
    """One pair from a source image ``(h, w)`` float [0, 1] -> NumPy parts.

    Returns dict with ``image0``, ``image1`` ``(H, W)`` float32, ``mask0``, ``mask1`` ``(H, W)``
    bool, ``H_0to1`` ``(3, 3)`` float64 and ``scale`` (source pixels per view-0 pixel).
    """
    W, Ht = size
    h, w = src.shape
    s_max = min(w / W, h / Ht)
    s = min(rng.uniform(*crop_scale), s_max)
    ox, oy = rng.uniform(0.0, w - W * s), rng.uniform(0.0, h - Ht * s)  # crop's top-left edge
    A0 = np.array([[1 / s, 0, (0.5 - ox) / s - 0.5], [0, 1 / s, (0.5 - oy) / s - 0.5], [0, 0, 1.0]])
    H = sample_homography(rng, W, Ht, **(homography or {}))
    img0, _ = warp_view(src, A0, W, Ht)
    img1, mask1 = warp_view(src, H @ A0, W, Ht)
    if photometric is not None:
        img0 = photometric_augment(img0, rng, photometric)
        img1 = photometric_augment(img1, rng, photometric)
    return {
        "image0": img0,
        "image1": img1,
        "mask0": np.ones((Ht, W), dtype=bool),
        "mask1": mask1,
        "H_0to1": H,
        "scale": s,
    }


class HomographyDataset(Dataset):
    """Random homography pairs over a folder of images -> homography-path sample dicts.

    Args:
        root: folder searched recursively for images.
        size: output ``(W, H)`` of both views.
        length: items per epoch (default: number of images); item ``i`` uses image ``i % n``.
        seed: None -> fresh randomness each call; int -> item ``i`` is deterministic.
        photometric: True / a :class:`PhotometricConfig` / dict of its fields; False disables.
        homography: keyword arguments of :func:`sample_homography`.
        crop_scale: range of source pixels per view-0 pixel (capped by the image size).
        split, holdout: "train"/"val"/"all"; "val" keeps files whose relative path hashes below
            ``holdout`` (:func:`affineformer.data.common.in_split`).
        file_list: instead of searching ``root``, a text file with one image path per line, relative
            to the list's folder (e.g. ``train.txt`` / ``heldout.txt`` written by
            ``scripts/fetch_training_photos.py``, so that the photo manifest's split is the one used);
            ``split`` is then ignored. Files named ``*_mask.*`` are never used as images.
    """

    def __init__(
        self,
        root: str | Path | None = None,
        size: tuple[int, int] = (640, 480),
        length: int | None = None,
        seed: int | None = None,
        photometric: bool | PhotometricConfig | dict = True,
        homography: dict | None = None,
        crop_scale: tuple[float, float] = (1.0, 2.0),
        split: str = "all",
        holdout: float = 0.1,
        file_list: str | Path | None = None,
    ) -> None:
        if file_list is not None:
            lst = Path(file_list).expanduser()
            if not lst.is_file():
                raise UserError(f"image list not found: {lst}")
            self.root = lst.parent
            names = [ln.strip() for ln in lst.read_text().splitlines() if ln.strip()]
            self.files = [self.root / n for n in names if not Path(n).stem.endswith("_mask")]
            missing = [p for p in self.files if not p.is_file()]
            if missing:
                raise UserError(f"{len(missing)} image(s) of {lst} are missing, e.g. {missing[0]}")
        elif root is not None:
            self.root = Path(root).expanduser()
            files = [p for p in find_images(self.root) if not p.stem.endswith("_mask")]
            self.files = [p for p in files if in_split(p.relative_to(self.root).as_posix(), split, holdout)]
        else:
            raise UserError("homography dataset needs `root` or `file_list`")
        if not self.files:
            raise UserError(f"no images for split {split!r} under {self.root}")
        self.size = (int(size[0]), int(size[1]))
        self.length = len(self.files) if length is None else int(length)
        self.seed = seed
        self.photometric = resolve_photometric(photometric)
        self.homography = dict(homography or {})
        self.crop_scale = (float(crop_scale[0]), float(crop_scale[1]))

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        path = self.files[index % len(self.files)]
        rng = np.random.default_rng() if self.seed is None else np.random.default_rng([self.seed, index])
        part = make_homography_pair(
            read_gray(path), rng, self.size, self.crop_scale, self.homography, self.photometric
        )
        rel = path.relative_to(self.root).as_posix()
        scale = f32([part["scale"], part["scale"]])
        return {
            "image0": image_tensor(part["image0"]),
            "image1": image_tensor(part["image1"]),
            "mask0": torch.from_numpy(part["mask0"]),
            "mask1": torch.from_numpy(part["mask1"]),
            "H_0to1": f32(part["H_0to1"]),
            "scale0": scale,
            "scale1": scale.clone(),
            "dataset_name": "homography",
            "pair_names": (f"{rel}#{index}/0", f"{rel}#{index}/1"),
        }
