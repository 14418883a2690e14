"""Correlation-based fine refinement at 1/2 resolution (paper Sec. 3.4, second paragraph).

For each coarse match, ``w x w`` windows (w = 5) of 1/2-resolution features are read around the two
coarse cell centres, every source feature is correlated with every target feature, and the
correlation volume (``w^2`` channels over the ``w x w`` target grid) goes through a small conv
refiner that regresses the residual of the target point.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .geometry import grid_to_pixel, normalize_for_grid_sample, pixel_to_grid
from .local_attention import patch_offsets


def cell_centers_px(ids: torch.Tensor, w_c: int, stride: int = 8) -> torch.Tensor:
    """Coarse cell indices ``(K,)`` of a grid ``w_c`` wide -> cell-centre pixels ``(K, 2)``."""
    xy = torch.stack([ids % w_c, torch.div(ids, w_c, rounding_mode="floor")], dim=-1).float()
    return grid_to_pixel(xy, stride)


def sample_windows(feat: torch.Tensor, b_ids: torch.Tensor, centers_px: torch.Tensor, w: int) -> torch.Tensor:
    """Bilinearly read ``w x w`` windows of a 1/2 map around pixel positions.

    Args: ``feat`` (B, C, H2, W2); ``b_ids`` (K,); ``centers_px`` (K, 2) full-resolution pixels.
    Returns: ``(K, w*w, C)`` (row-major window order).
    """
    k = centers_px.shape[0]
    c = feat.shape[1]
    h2, w2 = feat.shape[-2:]
    pos = pixel_to_grid(centers_px, 2)[:, None, :] + patch_offsets(w, feat.device)  # (K, w*w, 2) in 1/2 grid
    grid = normalize_for_grid_sample(pos, h2, w2).to(feat.dtype)
    out = feat.new_zeros(k, w * w, c)
    for bi in torch.unique(b_ids).tolist():  # loop over the batch only
        sel = (b_ids == bi).nonzero(as_tuple=True)[0]
        s = F.grid_sample(
            feat[bi : bi + 1], grid[sel][None], mode="bilinear", align_corners=False
        )  # (1,C,k,w*w)
        out[sel] = s[0].permute(1, 2, 0)
    return out


class FineRefiner(nn.Module):
    """Conv refiner on the ``w^2 x w^2`` correlation between source and target windows.

    Output: offset ``(K, 2)`` in ``[-1, 1]`` units of the window radius ``R = (w // 2) * 2`` pixels.
    """

    def __init__(self, fine_dim: int, window: int = 5, hidden: int = 64) -> None:
        super().__init__()
        self.w = window
        self.proj = nn.Linear(fine_dim, fine_dim)  # applied to the sampled windows only (linear: commutes)
        p = window * window
        self.net = nn.Sequential(
            nn.Conv2d(p, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Linear(hidden * p, 2)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    @property
    def radius_px(self) -> float:
        return float((self.w // 2) * 2)

    def forward(
        self,
        feat_f0: torch.Tensor,
        feat_f1: torch.Tensor,
        b_ids: torch.Tensor,
        center0: torch.Tensor,
        center1: torch.Tensor,
    ) -> torch.Tensor:
        """``feat_f*`` (B, Cf, H2, W2); ``b_ids`` (K,); ``center*`` (K, 2) pixels. Returns offset (K, 2)."""
        if b_ids.numel() == 0:
            return center1.new_zeros(0, 2)
        p0 = self.proj(sample_windows(feat_f0, b_ids, center0, self.w))
        p1 = self.proj(sample_windows(feat_f1, b_ids, center1, self.w))
        corr = torch.einsum("kic,kjc->kij", p0, p1) * p0.shape[-1] ** -0.5  # (K, src w^2, tgt w^2)
        corr = corr.reshape(-1, self.w * self.w, self.w, self.w)
        return torch.tanh(self.head(self.net(corr).flatten(1)).float())
