"""Reading feature maps at continuous grid positions: the one home of the window sampling used by the
deformable local attention (affine target patches at 1/8, Sec. 3.2.3) and the fine refinement
(``w x w`` windows at 1/2, Sec. 3.4).

Positions are grid coordinates ``(x, y)`` of the map being read: the centre of cell ``(i, j)`` is
``(j, i)`` (docs/conventions.md). Reads are bilinear (or nearest) with zeros outside the map.
Positions and interpolation weights are fp32 whatever the features' dtype (a bf16 position is off by up
to half a cell beyond 128 cells); the values read come back in the features' dtype.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import no_autocast, normalize_for_grid_sample


def patch_offsets(n: int, device=None) -> torch.Tensor:
    """``(n*n, 2)`` offsets (x, y) of an ``n x n`` patch of unit spacing centred on 0, row-major."""
    r = torch.arange(n, device=device, dtype=torch.float32) - (n - 1) / 2.0
    ys, xs = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([xs, ys], dim=-1).reshape(-1, 2)


def sample_map(feat: torch.Tensor, pos: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Read ``feat`` ``(B, C, H, W)`` at ``pos`` ``(B, Hg, Wg, 2)`` (grid coordinates of ``feat``).

    Returns ``(B, C, Hg, Wg)``; positions outside the map read zeros.
    """
    h, w = feat.shape[-2:]
    with no_autocast(feat.device):
        grid = normalize_for_grid_sample(pos.float(), h, w)
        out = F.grid_sample(feat.float(), grid, mode=mode, padding_mode="zeros", align_corners=False)
    return out.to(feat.dtype)


def sample_points(feat: torch.Tensor, b_ids: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Bilinearly read points of a batch of maps, each point from its own batch element.

    The same bilinear weights as :func:`sample_map` (zeros outside the map), computed and accumulated in
    fp32 and applied to gathered feature rows, so there is no loop over the batch and no data-dependent
    control flow.

    Args: ``feat`` (B, C, H, W); ``b_ids`` (K,) long; ``pos`` (K, P, 2) grid coordinates of ``feat``.
    Returns: ``(K, P, C)`` in ``feat``'s dtype.
    """
    b, c, h, w = feat.shape
    rows = feat.permute(0, 2, 3, 1).reshape(b * h * w, c)  # a view for channels-last maps
    with no_autocast(feat.device):
        pos = pos.float()
        x, y = pos[..., 0], pos[..., 1]
        x0, y0 = torch.floor(x), torch.floor(y)
        out = torch.zeros(*pos.shape[:-1], c, device=feat.device)
        for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):  # the four bilinear taps
            xi, yi = x0 + dx, y0 + dy
            weight = (1.0 - (x - xi).abs()) * (1.0 - (y - yi).abs())
            inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
            index = (b_ids[:, None] * h + yi.clamp(0, h - 1).long()) * w + xi.clamp(0, w - 1).long()
            out = out + rows[index].float() * (weight * inside)[..., None]
    return out.to(feat.dtype)


def sample_windows(feat: torch.Tensor, b_ids: torch.Tensor, centers: torch.Tensor, w: int) -> torch.Tensor:
    """Bilinearly read ``w x w`` windows of unit spacing around points of a batch of maps.

    Args: ``feat`` (B, C, H, W); ``b_ids`` (K,) batch index of each point; ``centers`` (K, 2) window
    centres in grid coordinates of ``feat``.
    Returns: ``(K, w*w, C)`` (row-major window order).
    """
    return sample_points(feat, b_ids, centers[:, None, :] + patch_offsets(w, feat.device))
