"""Small pure geometry helpers shared by the model, supervision and evaluation.

Pixel convention (docs/conventions.md): the centre of pixel (0, 0) is (0, 0); cell ``c`` of a grid
with stride ``s`` is centred at pixel ``s * c + (s - 1) / 2``.
"""

from __future__ import annotations

import torch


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
