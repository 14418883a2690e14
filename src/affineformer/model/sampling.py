"""Reading feature maps at continuous grid positions: the one home of the window sampling used by the
deformable local attention (affine target patches at 1/8, Sec. 3.2.3) and the fine refinement
(``w x w`` windows at 1/2, Sec. 3.4).

Positions are grid coordinates ``(x, y)`` of the map being read: the centre of cell ``(i, j)`` is
``(j, i)`` (docs/conventions.md). Reads are bilinear (or nearest) with zeros outside the map.
Positions and the reads are fp32 whatever the features' dtype (a bf16 position is off by up to half a
cell beyond 128 cells); the values read come back in the features' dtype.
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


def window_ready(feat: torch.Tensor) -> torch.Tensor:
    """``feat`` ``(1, C, H, W)`` as repeated window reads of it want it: fp32 (the reads are fp32, and
    would otherwise convert the whole map on every read) in ``torch.channels_last`` memory format
    (``grid_sample`` on a CPU reads a channels-last map 3-5x faster than a planar one, with the same
    values to the bit: benchmarks/window_reads.py). Maps of a batch of several are left as they are
    (:func:`sample_points` stacks them into a new planar map)."""
    if feat.shape[0] != 1:
        return feat
    return feat.float().contiguous(memory_format=torch.channels_last)


def sample_points(feat: torch.Tensor, b_ids: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """Bilinearly read points of a batch of maps, each point from its own batch element, in one
    ``grid_sample`` call (no loop over the batch, no data-dependent control flow).

    With more than one map, the maps are stacked vertically with one zero row between them and each
    point is moved down to its own map; positions are first clamped to ``[-1, W] x [-1, H]``, which
    changes nothing (a bilinear read one cell or more outside a zero-padded map is zero), so the zero
    rows give exactly the zero padding of a read of the map alone.

    Args: ``feat`` (B, C, H, W); ``b_ids`` (K,) long; ``pos`` (K, P, 2) grid coordinates of ``feat``.
    Returns: ``(K, P, C)`` in ``feat``'s dtype.
    """
    b, c, h, w = feat.shape
    with no_autocast(feat.device):
        pos = pos.float()
        if b > 1:
            x = pos[..., 0].clamp(-1.0, float(w))
            y = pos[..., 1].clamp(-1.0, float(h)) + (b_ids * (h + 1)).to(pos.dtype)[:, None]
            pos = torch.stack([x, y], dim=-1)
            tall = torch.cat([feat, feat.new_zeros(b, c, 1, w)], dim=2)  # (B, C, H + 1, W)
            feat = tall.permute(1, 0, 2, 3).reshape(1, c, b * (h + 1), w)
    return sample_map(feat, pos[None])[0].permute(1, 2, 0)  # (K, P, C)


def sample_windows(feat: torch.Tensor, b_ids: torch.Tensor, centers: torch.Tensor, w: int) -> torch.Tensor:
    """Bilinearly read ``w x w`` windows of unit spacing around points of a batch of maps.

    Args: ``feat`` (B, C, H, W); ``b_ids`` (K,) batch index of each point; ``centers`` (K, 2) window
    centres in grid coordinates of ``feat``.
    Returns: ``(K, w*w, C)`` (row-major window order).
    """
    return sample_points(feat, b_ids, centers[:, None, :] + patch_offsets(w, feat.device))
