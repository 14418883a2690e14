"""Selective message fusion (paper Sec. 3.3, eq. 13)."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def fusion_weights(
    sigma: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor, gamma: torch.Tensor
) -> torch.Tensor:
    """Eq. 13: ``[p1, p2] = softmax(alpha, beta [1 + gamma ReLU(sigma_x + sigma_y)]^-1)``.

    Args:
        sigma: ``(..., 2)`` flow standard deviations ``(sigma_x, sigma_y)`` (not log sigma: decision for
            READING_NOTES note 8, since ``ReLU(log sigma)`` would ignore every sigma < 1 cell).
        alpha, beta, gamma: scalars (gamma >= 0 keeps the factor in (0, 1]).
    Returns:
        ``(..., 2)``: ``p1`` (global message weight), ``p2`` (local message weight).
    """
    s = F.relu(sigma[..., 0] + sigma[..., 1])
    local_logit = beta / (1.0 + gamma * s)
    logits = torch.stack([alpha.expand_as(local_logit), local_logit], dim=-1)
    return logits.softmax(dim=-1)


class SelectiveFusion(nn.Module):
    """Learnable ``alpha``, ``beta``, ``gamma`` of eq. 13 and the border rule of the supplement.

    ``gamma = softplus(gamma_raw)`` (decision: keeps ``1 + gamma ReLU(.)`` >= 1, no division by zero).
    """

    def __init__(self) -> None:
        super().__init__()
        self.alpha = nn.Parameter(torch.tensor(0.0))
        self.beta = nn.Parameter(torch.tensor(1.0))
        self.gamma_raw = nn.Parameter(torch.tensor(0.5413))  # softplus(0.5413) = 1

    def forward(
        self, m_g: torch.Tensor, m_l: torch.Tensor, sigma: torch.Tensor, border: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """
        Args:
            m_g, m_l: ``(B, C, H, W)`` global / local messages at 1/8.
            sigma: ``(B, H, W, 2)`` flow standard deviation at each source cell.
            border: ``(B, H, W)`` bool; where True the local message is dropped (``p2 = 0, p1 = 1``,
                decision: the remaining global message keeps its full weight).
        Returns:
            fused message ``(B, C, H, W)`` and the fusion score ``p2`` ``(B, H, W)``.
        """
        p = fusion_weights(sigma.float(), self.alpha, self.beta, F.softplus(self.gamma_raw))
        p1, p2 = p[..., 0], p[..., 1]
        if border is not None:
            p1 = torch.where(border, torch.ones_like(p1), p1)
            p2 = torch.where(border, torch.zeros_like(p2), p2)
        m = p1[:, None].to(m_g.dtype) * m_g + p2[:, None].to(m_l.dtype) * m_l
        return m, p2
