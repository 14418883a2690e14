"""Correlation-based fine refinement at 1/2 resolution (paper Sec. 3.4, second paragraph).

For each coarse match, ``w x w`` windows (w = 5) of 1/2-resolution features are read around the two
coarse cell centres, every source feature is correlated with every target feature, and the
correlation volume (``w^2`` channels over the ``w x w`` target grid) goes through a small conv
refiner that regresses the residual of the target point.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from ..geometry import grid_to_pixel, pixel_to_grid
from .sampling import sample_windows
from .tracing import exporting

#: Points per block of :meth:`FineRefiner.offset` at inference on a CPU (see there).
CPU_BLOCK = 1024


def cell_centers_px(ids: torch.Tensor, w_c: int, stride: int = 8) -> torch.Tensor:
    """Coarse cell indices ``(K,)`` of a grid ``w_c`` wide -> cell-centre pixels ``(K, 2)``."""
    y = torch.div(ids, w_c, rounding_mode="floor")
    xy = torch.stack([ids - y * w_c, y], dim=-1).float()  # ids % w_c (ids >= 0), which ONNX export lacks
    return grid_to_pixel(xy, stride)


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

    def source(self, feat_f0: torch.Tensor, b_ids: torch.Tensor, center0: torch.Tensor) -> torch.Tensor:
        """Projected source windows ``(K, w*w, Cf)`` around ``center0`` (K, 2) pixels of ``feat_f0``
        (B, Cf, H2, W2): the part of :meth:`forward` that does not change between refinement passes."""
        return self.proj(sample_windows(feat_f0, b_ids, pixel_to_grid(center0, 2), self.w))

    def offset(
        self, source: torch.Tensor, feat_f1: torch.Tensor, b_ids: torch.Tensor, center1: torch.Tensor
    ) -> torch.Tensor:
        """Offset ``(K, 2)`` of the target point from ``center1`` (K, 2) pixels, given :meth:`source`."""
        if not exporting() and b_ids.numel() == 0:  # an exported graph handles K = 0 by itself
            return center1.new_zeros(0, 2)
        # (exporting first: an exported graph has no blocks, and its symbolic K must not meet a comparison)
        if not exporting() and center1.device.type == "cpu" and not torch.is_grad_enabled() \
                and len(b_ids) > CPU_BLOCK:
            # the same per-point computation in blocks: 1.3-1.5x faster on a CPU core, whose caches then
            # hold a block's correlation volumes and conv activations (6000 points, 4 passes, one thread,
            # three runs: 2083 -> 1436, 1874 -> 1419, 2506 -> 1710 ms, identical offsets;
            # benchmarks/refiner_blocks.py)
            n = CPU_BLOCK
            parts = zip(source.split(n), b_ids.split(n), center1.split(n), strict=True)
            return torch.cat([self.offset(s, feat_f1, b, c) for s, b, c in parts])
        p1 = self.proj(sample_windows(feat_f1, b_ids, pixel_to_grid(center1, 2), self.w))
        corr = torch.einsum("kic,kjc->kij", source, p1) * source.shape[-1] ** -0.5  # (K, src w^2, tgt w^2)
        corr = corr.reshape(-1, self.w * self.w, self.w, self.w)
        return torch.tanh(self.head(self.net(corr).flatten(1)).float())

    def forward(
        self,
        feat_f0: torch.Tensor,
        feat_f1: torch.Tensor,
        b_ids: torch.Tensor,
        center0: torch.Tensor,
        center1: torch.Tensor,
    ) -> torch.Tensor:
        """``feat_f*`` (B, Cf, H2, W2); ``b_ids`` (K,); ``center*`` (K, 2) pixels. Returns offset (K, 2)."""
        return self.offset(self.source(feat_f0, b_ids, center0), feat_f1, b_ids, center1)
