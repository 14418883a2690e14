"""Intermediate flow regression from the global cross attention (paper Sec. 3.2.1, eq. 7).

``Phi = Conv(A_hat P)``: the head-averaged attention ``A_hat`` (B, N, M) at 1/32 aggregates target
position embeddings ``P`` (M, D); a small convolutional decoder regresses, for every source 1/32
cell, the flow ``(u_x, u_y)`` and its uncertainty parametrised as ``w = log sigma`` (supplement).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from ..geometry import grid_coordinates, grid_to_pixel, no_autocast
from .position_encoding import sinusoidal_embedding


def token_centers(h32: int, w32: int, pool: int, device=None) -> torch.Tensor:
    """``(h32*w32, 2)`` centres of 1/32 cells in 1/8-grid coordinates: ``pool * c + (pool - 1) / 2``."""
    return grid_to_pixel(grid_coordinates(h32, w32, device=device), pool).reshape(-1, 2)


class FlowHead(nn.Module):
    """Eq. 7 decoder.

    Decision (READING_NOTES note 3): ``P = [X, PE(X)]``, the target 1/32 cell centres ``X`` (in target
    1/8-grid units) concatenated with their sinusoidal embedding. The decoder is a conv stack on
    ``A_hat PE(X)`` whose first two output channels are added to ``A_hat X`` (the attention's expected
    target position), i.e. a convolution over ``A_hat P`` with a fixed identity path on the ``X``
    channels. This keeps eq. 7 and makes the flow meaningful from the first step of training.
    Outputs ``u`` in target 1/8-grid coordinates and ``w = log sigma`` in 1/8 cells.
    """

    def __init__(self, dim: int, hidden: int, pool: int = 4) -> None:
        super().__init__()
        self.dim, self.pool = dim, pool
        self.decoder = nn.Sequential(
            nn.Conv2d(dim, hidden, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(hidden, hidden, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(hidden, 4, 1),
        )
        nn.init.zeros_(self.decoder[-1].weight)
        nn.init.zeros_(self.decoder[-1].bias)

    def forward(
        self, a_hat: torch.Tensor, hw_s: tuple[int, int], hw_t: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``a_hat`` (B, N, M) with N = h*w source and M = ht*wt target 1/32 cells.

        Returns ``u`` (B, h, w, 2) and ``log_sigma`` (B, h, w, 2).
        """
        b = a_hat.shape[0]
        h, w = hw_s
        x_t = token_centers(*hw_t, self.pool, device=a_hat.device)  # (M, 2)
        p_t = sinusoidal_embedding(x_t, self.dim).to(a_hat.dtype)  # (M, D)
        agg = (a_hat @ p_t).transpose(1, 2).reshape(b, self.dim, h, w)
        with no_autocast(a_hat.device):  # the expected position is geometry: fp32 under autocast too
            expected = (a_hat.float() @ x_t).reshape(b, h, w, 2)
        out = self.decoder(agg).permute(0, 2, 3, 1).float()
        u = expected + out[..., :2]
        log_sigma = out[..., 2:].clamp(-8.0, 8.0)
        return u, log_sigma
