"""Reading feature maps at continuous grid positions: the one home of the window sampling used by the
deformable local attention (affine target patches at 1/8, Sec. 3.2.3) and the fine refinement
(``w x w`` windows at 1/2, Sec. 3.4).

Positions are grid coordinates ``(x, y)`` of the map being read: the centre of cell ``(i, j)`` is
``(j, i)`` (docs/conventions.md). Reads are bilinear (or nearest) with zeros outside the map.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import normalize_for_grid_sample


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
    grid = normalize_for_grid_sample(pos, h, w).to(feat.dtype)
    return F.grid_sample(feat, grid, mode=mode, padding_mode="zeros", align_corners=False)


def sample_windows(feat: torch.Tensor, b_ids: torch.Tensor, centers: torch.Tensor, w: int) -> torch.Tensor:
    """Bilinearly read ``w x w`` windows of unit spacing around points of a batch of maps.

    Args: ``feat`` (B, C, H, W); ``b_ids`` (K,) batch index of each point; ``centers`` (K, 2) window
    centres in grid coordinates of ``feat``.
    Returns: ``(K, w*w, C)`` (row-major window order).
    """
    k, c = centers.shape[0], feat.shape[1]
    pos = centers[:, None, :] + patch_offsets(w, feat.device)  # (K, w*w, 2)
    out = feat.new_zeros(k, w * w, c)
    for bi in torch.unique(b_ids).tolist():  # loop over the batch only
        sel = (b_ids == bi).nonzero(as_tuple=True)[0]
        out[sel] = sample_map(feat[bi : bi + 1], pos[sel][None])[0].permute(1, 2, 0)  # (k, w*w, C)
    return out
