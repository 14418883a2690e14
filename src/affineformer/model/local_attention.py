"""Affine-based deformable local attention at 1/8 (paper Sec. 3.2.3).

For every non-overlapping ``l x l`` source window ``S`` the window's affine ``f_aff`` projects a target
patch ``S_hat`` of ``alpha l x alpha l`` tokens, sampled bilinearly from the target feature map; the
``l^2`` source tokens attend to the ``(alpha l)^2`` target tokens. Everything is one batched
``grid_sample`` plus one fused attention call over all windows (no Python loop over windows).

Efficiency decision: the target features are sampled first and the keys/values projected on the
samples. Bilinear sampling and the bias-free projection are both linear, so the order does not change
the result (zero samples outside the map project to zero either way); sampling ``C`` channels instead
of the ``2C`` of the projections halves the cost of ``grid_sample``, which dominates on CPU, while the
projection of the (alpha^2 = 4 times more) sampled tokens is a matmul the AMX / tensor-core units
make cheap (measured: benchmarks/cost.py, README "Cost").
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry import grid_coordinates, grid_to_pixel
from .affine_field import apply_affine
from .attention import dot_product_attention
from .sampling import patch_offsets, sample_map


def window_centers(hw: int, ww: int, l: int, device=None) -> torch.Tensor:
    """``(hw, ww, 2)`` centres of the ``l x l`` windows in 1/8-grid coordinates (``l c + (l - 1) / 2``)."""
    return grid_to_pixel(grid_coordinates(hw, ww, device=device), l)


def target_patch_positions(aff: torch.Tensor, l: int, alpha: int) -> torch.Tensor:
    """Where the target tokens of each window are sampled.

    Args: ``aff`` (B, h, w, 2, 3) window affines (source -> target 1/8-grid coordinates).
    Returns: ``(B, h, w, (alpha l)^2, 2)`` target 1/8-grid coordinates: the affine image of an
    ``alpha l x alpha l`` grid of unit spacing centred on the window centre.
    """
    b, h, w = aff.shape[:3]
    pts = window_centers(h, w, l, aff.device)[:, :, None, :] + patch_offsets(alpha * l, aff.device)
    return apply_affine(aff, pts.unsqueeze(0).expand(b, -1, -1, -1, -1))


def border_windows(
    aff: torch.Tensor, l: int, mask_t: torch.Tensor | None, hw_t: tuple[int, int]
) -> torch.Tensor:
    """Supplement: "deprecate local message from border grids".

    Decision (READING_NOTES note 6): a window is a border grid when the affine image of the centre of
    any of its four corner cells falls outside the valid target region (outside the target map or in
    its padding). Returns ``(B, h, w)`` bool, True = border (its local message gets fusion score 0).
    """
    b, h, w = aff.shape[:3]
    c = (l - 1) / 2.0
    corners = torch.tensor([[-c, -c], [c, -c], [-c, c], [c, c]], device=aff.device)
    pts = window_centers(h, w, l, aff.device)[:, :, None, :] + corners
    tgt = apply_affine(aff, pts.unsqueeze(0).expand(b, -1, -1, -1, -1))  # (B, h, w, 4, 2)
    ht, wt = hw_t
    inside = (
        (tgt[..., 0] >= -0.5) & (tgt[..., 0] <= wt - 0.5) & (tgt[..., 1] >= -0.5) & (tgt[..., 1] <= ht - 0.5)
    )
    if mask_t is not None:
        m = sample_map(mask_t[:, None].float(), tgt.reshape(b, h, w * 4, 2), mode="nearest")
        inside = inside & (m[:, 0].reshape(b, h, w, 4) > 0.5)
    return ~inside.all(-1)


def sample_target_patches(
    feat: torch.Tensor, aff: torch.Tensor, l: int, alpha: int, mask: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinearly sample the affine target patch of every window (one ``grid_sample`` for all).

    Args:
        feat: ``(B, C, Ht, Wt)`` target map at 1/8; aff: ``(B, h, w, 2, 3)``; mask: ``(B, Ht, Wt)`` bool.
    Returns:
        tokens ``(B, h, w, (alpha l)^2, C)`` and validity ``(B, h, w, (alpha l)^2)`` bool (sample inside
        the valid target region: bilinear weight of valid cells > 0.5).
    """
    b, c, ht, wt = feat.shape
    h, w = aff.shape[1:3]
    n = alpha * l
    pos = target_patch_positions(aff, l, alpha)  # (B, h, w, n*n, 2)
    # lay the patches out as an image (B, h*n, w*n, 2) so that one grid_sample reads them all
    pos = pos.reshape(b, h, w, n, n, 2).transpose(2, 3).reshape(b, h * n, w * n, 2)
    tok = sample_map(feat, pos)
    tok = tok.reshape(b, c, h, n, w, n).permute(0, 2, 4, 3, 5, 1).reshape(b, h, w, n * n, c)
    valid_src = feat.new_ones(b, 1, ht, wt) if mask is None else mask[:, None].to(feat.dtype)
    valid = sample_map(valid_src, pos) > 0.5
    valid = valid.reshape(b, h, n, w, n).permute(0, 1, 3, 2, 4).reshape(b, h, w, n * n)
    return tok, valid


class DeformableLocalAttention(nn.Module):
    """Local attention between each source window and its affine-projected target patch."""

    def __init__(self, dim: int, n_heads: int, window: int = 4, alpha: int = 2) -> None:
        super().__init__()
        self.n_heads, self.l, self.alpha = n_heads, window, alpha
        self.q = nn.Conv2d(dim, dim, 1, bias=False)
        self.kv = nn.Conv2d(dim, 2 * dim, 1, bias=False)
        self.merge = nn.Conv2d(dim, dim, 1, bias=False)

    def forward(
        self, f_s: torch.Tensor, f_t: torch.Tensor, aff: torch.Tensor, mask_t: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Args:
            f_s: ``(B, C, H, W)`` source features at 1/8 (H, W multiples of l).
            f_t: ``(B, C, Ht, Wt)`` target features at 1/8.
            aff: ``(B, H/l, W/l, 2, 3)`` affine field (source -> target 1/8-grid coordinates).
            mask_t: ``(B, Ht, Wt)`` bool valid target cells, or None.
        Returns:
            ``m_l`` ``(B, C, H, W)`` local message and ``(B, H/l, W/l)`` bool, True where the window
            found no valid target token at all.
        """
        b, c, h, w = f_s.shape
        l, n = self.l, self.alpha * self.l
        hw, ww = h // l, w // l
        heads, d = self.n_heads, c // self.n_heads
        tok, valid = sample_target_patches(f_t, aff, l, self.alpha, mask_t)  # (B, hw, ww, n*n, C)
        tok = F.linear(tok, self.kv.weight.view(2 * c, c))  # the 1x1 conv's projection, on the samples
        kv = tok.reshape(b * hw * ww, n * n, 2, heads, d).permute(2, 0, 3, 1, 4)  # (2, B', heads, n*n, d)
        valid = valid.reshape(b * hw * ww, n * n)
        empty = ~valid.any(-1)
        valid = valid | empty[:, None]  # an all-masked row would give NaN; such windows are dropped later
        q = self.q(f_s).reshape(b, heads, d, hw, l, ww, l).permute(0, 3, 5, 1, 4, 6, 2)
        q = q.reshape(b * hw * ww, heads, l * l, d)
        out = dot_product_attention(q, kv[0], kv[1], valid[:, None, None, :])
        out = out.reshape(b, hw, ww, heads, l, l, d).permute(0, 3, 6, 1, 4, 2, 5).reshape(b, c, h, w)
        return self.merge(out), empty.reshape(b, hw, ww)
