"""Sinusoidal 2-D position encoding (paper Sec. 3, "position-encoded through element-wise summation
of sinusoidal signals"), computed from the grid size at run time: no maximum image size."""

from __future__ import annotations

import math

import torch


def _frequencies(n: int, base: float, device=None) -> torch.Tensor:
    """``w_k = base^(-k / n)``, k = 0..n-1 (fp32)."""
    return torch.exp(torch.arange(n, device=device, dtype=torch.float32) * (-math.log(base) / n))


def sinusoidal_embedding(coords: torch.Tensor, dim: int, base: float = 10000.0) -> torch.Tensor:
    """Embed (x, y) positions.

    Args:
        coords: ``(..., 2)`` positions in 1/8-grid cells (x, y).
        dim: embedding channels, a multiple of 4.
    Returns:
        ``(..., dim)``: channels ``4k..4k+3`` are sin(x w_k), cos(x w_k), sin(y w_k), cos(y w_k),
        with frequencies ``w_k = base^(-k / (dim/4))``, k = 0..dim/4-1. Always computed in fp32.
    """
    if dim % 4:
        raise ValueError("positional embedding dim must be a multiple of 4")
    n = dim // 4
    freqs = _frequencies(n, base, coords.device)
    x = coords[..., 0:1].float() * freqs
    y = coords[..., 1:2].float() * freqs
    emb = torch.stack([x.sin(), x.cos(), y.sin(), y.cos()], dim=-1)  # (..., n, 4)
    return emb.flatten(-2)


def position_encoding_map(h: int, w: int, dim: int, device=None) -> torch.Tensor:
    """``(1, dim, h, w)`` encoding of the integer cells of an h x w grid (fp32).

    Separable: the x and y halves are computed on a row and a column and broadcast, O((h + w) dim).
    """
    n = dim // 4
    freqs = _frequencies(n, 10000.0, device)
    x = torch.arange(w, device=device, dtype=torch.float32)[:, None] * freqs  # (w, n)
    y = torch.arange(h, device=device, dtype=torch.float32)[:, None] * freqs  # (h, n)
    ex = torch.stack([x.sin(), x.cos()], dim=-1)[None].expand(h, w, n, 2)
    ey = torch.stack([y.sin(), y.cos()], dim=-1)[:, None].expand(h, w, n, 2)
    emb = torch.cat([ex, ey], dim=-1).reshape(h, w, dim)  # channels 4k..4k+3: sin x, cos x, sin y, cos y
    return emb.permute(2, 0, 1).unsqueeze(0)
