"""Small pure geometry helpers shared by the model, the matcher layer, supervision and evaluation.

Pixel convention (docs/conventions.md): the centre of pixel (0, 0) is (0, 0); cell ``c`` of a grid
with stride ``s`` is centred at pixel ``s * c + (s - 1) / 2``.
"""

from __future__ import annotations

import numpy as np
import torch


def no_autocast(device: torch.device | str) -> torch.autocast:
    """A region where autocast is off, so geometry runs in the dtype of its inputs (fp32).

    Precision policy (docs/design.md, "Mixed precision"): under bf16/fp16 autocast the features and the
    matmul-heavy layers run in the low dtype, while coordinates, ground truth, losses, the flow
    expectation, the affine fit and its application, sampling positions and weights, keypoints, the
    similarity logits and the dual softmax are computed in fp32 inside such regions.
    """
    return torch.autocast(device_type=torch.device(device).type, enabled=False)


def grid_to_pixel(g: torch.Tensor, stride: int) -> torch.Tensor:
    """Grid coordinates (any shape) of a stride-``stride`` grid -> pixel coordinates."""
    return g * stride + (stride - 1) / 2.0


def pixel_to_grid(p: torch.Tensor, stride: int) -> torch.Tensor:
    """Pixel coordinates -> continuous grid coordinates of a stride-``stride`` grid."""
    return (p - (stride - 1) / 2.0) / stride


def grid_coordinates(h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """(h, w, 2) tensor of (x, y) integer cell coordinates of an h x w grid."""
    ys = torch.arange(h, device=device, dtype=dtype)
    xs = torch.arange(w, device=device, dtype=dtype)
    ys, xs = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xs, ys], dim=-1)


def normalize_for_grid_sample(g: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Grid coordinates (x, y) of an h x w map -> [-1, 1] coordinates for ``grid_sample``
    with ``align_corners=False``. Shape ``(..., 2)`` preserved."""
    scale = torch.tensor([2.0 / w, 2.0 / h], device=g.device, dtype=g.dtype)
    return (g + 0.5) * scale - 1.0


def clamp_to_image(pts: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """``(K, 2)`` pixels clamped to the pixel centres of a ``height`` x ``width`` image,
    ``[0, width - 1] x [0, height - 1]``."""
    return torch.stack([pts[:, 0].clamp(0, width - 1), pts[:, 1].clamp(0, height - 1)], -1)


def apply_homography(H: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Map ``(N, 2)`` pixels by a ``(3, 3)`` homography (float64 NumPy).

    Returns ``(N, 2)`` points and their ``(N,)`` homogeneous ``w`` (``w <= 0``: behind the camera /
    through the line at infinity; points with ``w == 0`` come back non-finite).
    """
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    ph = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ np.asarray(H, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return ph[:, :2] / ph[:, 2:3], ph[:, 2]


def image_corners(width: int, height: int) -> np.ndarray:
    """``(4, 2)`` centres of the corner pixels: ``(0,0), (W-1,0), (W-1,H-1), (0,H-1)``."""
    w, h = float(width - 1), float(height - 1)
    return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])


def homography_transfer_error(H: np.ndarray, k0: np.ndarray, k1: np.ndarray) -> np.ndarray:
    """``|| H k0 - k1 ||`` in pixels for matches ``(K, 2)`` -> ``(K,)`` (inf where H k0 is not finite)."""
    err = np.linalg.norm(apply_homography(H, k0)[0] - np.asarray(k1, dtype=np.float64).reshape(-1, 2), axis=1)
    return np.where(np.isfinite(err), err, np.inf)


def normalize_keypoints(keypoints: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` -> K-normalised image coordinates ``((x - cx) / fx, (y - cy) / fy)`` (zero
    skew, as in every camera of the package)."""
    K = np.asarray(K, dtype=np.float64)
    return (np.asarray(keypoints, dtype=np.float64) - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` of a 3-vector (float64)."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
