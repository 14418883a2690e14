"""Common interface of the matchers compared by the evaluation.

Every method is an object with a ``name`` and ``match(image0, image1) -> (keypoints0, keypoints1, scores)``:
``image*`` are grayscale ``(H, W)`` arrays, ``uint8`` in [0, 255] or float in [0, 1]; the result is
``(K, 2)`` float64 pixel coordinates in the given images (pixel convention of
``docs/conventions.md``: centre of pixel (0, 0) at (0, 0)) and ``(K,)`` scores, higher = better.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import UserError

MatchResult = tuple[np.ndarray, np.ndarray, np.ndarray]


@runtime_checkable
class Method(Protocol):
    """A two-view matcher."""

    name: str

    def match(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        """Match two grayscale images; see the module docstring."""
        ...


def check_gray(image: np.ndarray) -> np.ndarray:
    """Validate a grayscale ``(H, W)`` image (uint8 or float in [0, 1]); UserError otherwise."""
    image = np.asarray(image)
    if image.ndim != 2 or image.shape[0] < 8 or image.shape[1] < 8:
        raise UserError(f"expected a grayscale (H, W) image of at least 8x8 pixels, got shape {image.shape}")
    if image.dtype != np.uint8 and not np.issubdtype(image.dtype, np.floating):
        raise UserError(f"expected a uint8 or float image, got dtype {image.dtype}")
    return image


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Grayscale image -> ``uint8`` (floats are read as [0, 1])."""
    image = check_gray(image)
    if image.dtype == np.uint8:
        return image
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def to_float(image: np.ndarray) -> np.ndarray:
    """Grayscale image -> ``float32`` in [0, 1] (uint8 is divided by 255)."""
    image = check_gray(image)
    if image.dtype == np.uint8:
        return image.astype(np.float32) / 255.0
    return np.clip(image, 0.0, 1.0).astype(np.float32)


def to_tensor(image: np.ndarray, device="cpu", channels: int = 1):
    """Grayscale image -> ``(1, channels, H, W)`` float32 torch tensor in [0, 1] on ``device``."""
    import torch

    t = torch.from_numpy(np.ascontiguousarray(to_float(image)))[None, None].to(device)
    return t.expand(1, channels, *t.shape[-2:]).contiguous() if channels != 1 else t


def empty_result() -> MatchResult:
    """No matches."""
    return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0,))


def as_result(keypoints0, keypoints1, scores) -> MatchResult:
    """Arrays (NumPy or torch) -> float64 NumPy ``(K, 2), (K, 2), (K,)``."""

    def arr(x) -> np.ndarray:
        if hasattr(x, "detach"):
            x = x.detach().cpu().numpy()
        return np.asarray(x, dtype=np.float64)

    k0, k1, s = arr(keypoints0).reshape(-1, 2), arr(keypoints1).reshape(-1, 2), arr(scores).reshape(-1)
    if not (len(k0) == len(k1) == len(s)):
        raise ValueError(f"inconsistent match arrays: {len(k0)}, {len(k1)}, {len(s)}")
    return k0, k1, s


def mutual_nearest_neighbours(desc0: np.ndarray, desc1: np.ndarray, metric: str = "l2") -> tuple:
    """Mutual nearest neighbours of two descriptor sets ``(N, D)``, ``(M, D)``.

    ``metric`` "l2" (float descriptors) or "cosine" (L2-normalised; similarity). Returns index
    arrays ``(K,)``, ``(K,)`` and the distances (l2) or similarities (cosine) ``(K,)``.
    """
    if len(desc0) == 0 or len(desc1) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)
    d0, d1 = np.asarray(desc0, dtype=np.float32), np.asarray(desc1, dtype=np.float32)
    sim = d0 @ d1.T
    if metric == "l2":
        dist = (d0 * d0).sum(1)[:, None] + (d1 * d1).sum(1)[None] - 2 * sim
        cost = dist
    elif metric == "cosine":
        cost = -sim
    else:
        raise ValueError(f"unknown metric {metric!r}")
    nn01 = cost.argmin(1)
    nn10 = cost.argmin(0)
    i0 = np.nonzero(nn10[nn01] == np.arange(len(d0)))[0]
    i1 = nn01[i0]
    val = np.sqrt(np.maximum(cost[i0, i1], 0)) if metric == "l2" else sim[i0, i1]
    return i0, i1, val
