"""Shared helpers of the datasets: image/depth I/O, resizing and padding, sample-dict assembly.

Resizing follows the pixel convention of ``docs/conventions.md`` (pixel centres at integers):
an image resized by ``scale = (sx, sy)`` original pixels per new pixel maps new pixel ``x'`` to
original ``x = (x' + 0.5) * sx - 0.5`` (what ``cv2.resize`` does), so intrinsics become
``fx' = fx / sx``, ``cx' = (cx + 0.5) / sx - 0.5`` (:func:`scale_intrinsics`).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import UserError

#: Keys of a depth-path sample dict (docs/conventions.md, "Sample dict"), for checks by consumers.
DEPTH_SAMPLE_KEYS = frozenset(
    {
        "image0",
        "image1",
        "mask0",
        "mask1",
        "depth0",
        "depth1",
        "K0",
        "K1",
        "T_0to1",
        "T_1to0",
        "scale0",
        "scale1",
        "dataset_name",
        "pair_names",
    }
)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image file as grayscale float32 ``(H, W)`` in [0, 1]; UserError if missing/corrupt."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"image not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH)
    if img is None or img.size == 0:
        raise UserError(f"cannot decode image: {path}")
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    return img.astype(np.float32) / scale


def read_depth_h5(path: str | Path, key: str = "depth") -> np.ndarray:
    """Read a MegaDepth depth map ``(H, W)`` float32 metres from an ``.h5`` file (dataset ``key``)."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise UserError(f"depth file not found: {path}")
    try:
        with h5py.File(path, "r") as f:
            depth = np.asarray(f[key], dtype=np.float32)
    except (OSError, KeyError) as exc:
        raise UserError(f"cannot read depth {path}: {exc}") from exc
    if depth.ndim != 2:
        raise UserError(f"depth in {path} is not a 2-D map (shape {depth.shape})")
    return np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)


def resized_size(w: int, h: int, resize: int | None, df: int) -> tuple[int, int]:
    """Size ``(W', H')`` with the longest side resized to ``resize`` (None: kept), each side floored
    to a multiple of ``df`` (at least ``df``)."""
    if resize is not None:
        r = resize / max(w, h)
        w, h = int(round(w * r)), int(round(h * r))
    return max(df, w // df * df), max(df, h // df * df)


def resize_image(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize ``(H, W)`` image to ``size = (W', H')``: area filter when shrinking, bilinear otherwise."""
    h, w = img.shape[:2]
    if (w, h) == tuple(size):
        return img
    interp = cv2.INTER_AREA if size[0] < w and size[1] < h else cv2.INTER_LINEAR
    return cv2.resize(img, tuple(size), interpolation=interp)


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a depth map (no mixing across depth edges), centre aligned:
    new pixel ``x'`` takes original pixel ``floor((x' + 0.5) * w / W')``."""
    h, w = depth.shape
    if (w, h) == tuple(size):
        return depth
    xs = np.minimum(((np.arange(size[0]) + 0.5) * (w / size[0])).astype(np.int64), w - 1)
    ys = np.minimum(((np.arange(size[1]) + 0.5) * (h / size[1])).astype(np.int64), h - 1)
    return depth[ys[:, None], xs[None, :]]


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """``(3, 3)`` intrinsics of an image resized by ``sx, sy`` original pixels per new pixel."""
    S = np.array([[1.0 / sx, 0.0, 0.5 / sx - 0.5], [0.0, 1.0 / sy, 0.5 / sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ np.asarray(K, dtype=np.float64)


def pad_bottom_right(arr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pad ``(H, W)`` ``arr`` bottom-right to ``size = (W', H')``; also returns the ``(H', W')``
    bool mask of real pixels."""
    h, w = arr.shape[:2]
    if size[0] < w or size[1] < h:
        raise ValueError(f"cannot pad {w}x{h} to smaller {size[0]}x{size[1]}")
    out = np.zeros((size[1], size[0]) + arr.shape[2:], dtype=arr.dtype)
    out[:h, :w] = arr
    mask = np.zeros((size[1], size[0]), dtype=bool)
    mask[:h, :w] = True
    return out, mask


def padded_side(resize: int | None, w: int, h: int, df: int) -> int:
    """Side of the square padding: ``ceil(resize / df) * df`` (or of the longest side if None)."""
    side = resize if resize is not None else max(w, h)
    return int(math.ceil(side / df) * df)


def relative_pose(T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """``T_0to1 = T1 @ inv(T0)`` for world-to-camera poses ``(4, 4)``."""
    return np.asarray(T1, dtype=np.float64) @ np.linalg.inv(np.asarray(T0, dtype=np.float64))


def image_tensor(img: np.ndarray) -> torch.Tensor:
    """``(H, W)`` float array -> ``(1, H, W)`` float32 tensor clipped to [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(np.clip(img, 0.0, 1.0), dtype=np.float32))[None]


def f32(a: np.ndarray | Sequence[float]) -> torch.Tensor:
    """Array -> float32 tensor (copy)."""
    return torch.from_numpy(np.array(a, dtype=np.float32))


def depth_sample(
    name: str,
    pair_names: tuple[str, str],
    images: tuple[np.ndarray, np.ndarray],
    masks: tuple[np.ndarray, np.ndarray],
    depths: tuple[np.ndarray, np.ndarray],
    Ks: tuple[np.ndarray, np.ndarray],
    T_0to1: np.ndarray,
    scales: tuple[Sequence[float], Sequence[float]],
) -> dict:
    """Assemble the depth-path sample dict of ``docs/conventions.md`` from NumPy parts."""
    T = np.asarray(T_0to1, dtype=np.float64)
    return {
        "image0": image_tensor(images[0]),
        "image1": image_tensor(images[1]),
        "mask0": torch.from_numpy(np.ascontiguousarray(masks[0], dtype=bool)),
        "mask1": torch.from_numpy(np.ascontiguousarray(masks[1], dtype=bool)),
        "depth0": f32(depths[0]),
        "depth1": f32(depths[1]),
        "K0": f32(Ks[0]),
        "K1": f32(Ks[1]),
        "T_0to1": f32(T),
        "T_1to0": f32(np.linalg.inv(T)),
        "scale0": f32(scales[0]),
        "scale1": f32(scales[1]),
        "dataset_name": name,
        "pair_names": (str(pair_names[0]), str(pair_names[1])),
    }


def split_fraction(key: str) -> float:
    """Deterministic number in [0, 1) from a string (sha1), used for train/val splits."""
    return int.from_bytes(hashlib.sha1(key.encode("utf-8")).digest()[:8], "big") / 2.0**64


def in_split(key: str, split: str, holdout: float) -> bool:
    """True when ``key`` belongs to ``split``: "val" holds the ``holdout`` fraction (by
    :func:`split_fraction`), "train" the rest, "all" everything."""
    if split == "all":
        return True
    if split not in ("train", "val"):
        raise UserError(f"unknown split {split!r}; expected 'train', 'val' or 'all'")
    held = split_fraction(key) < holdout
    return held if split == "val" else not held


def find_images(root: str | Path, suffixes: Iterable[str] = IMAGE_SUFFIXES) -> list[Path]:
    """All image files under ``root`` (recursive), sorted; UserError if the folder is missing."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"image folder not found: {root}")
    suffixes = tuple(s.lower() for s in suffixes)
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in suffixes)


def collect_npz(spec: str | Path | Sequence[str | Path], what: str) -> list[Path]:
    """Expand one ``.npz``, a folder of them, or a list of both into a sorted list of files."""
    items = [spec] if isinstance(spec, str | Path) else list(spec)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out.extend(sorted(p.glob("*.npz")))
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"{what} not found: {p}")
    if not out:
        raise UserError(f"no {what} .npz files in {spec}")
    return out


def load_npz(path: Path) -> dict:
    """Load an ``.npz`` (pickle allowed, as the LoFTR indices need it) into a dict; UserError if corrupt."""
    try:
        with np.load(path, allow_pickle=True) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile/pickle errors of all kinds
        raise UserError(f"cannot read {path}: {exc}") from exc
