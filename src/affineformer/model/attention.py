"""Global attention at 1/32 and the feed-forward update (paper Sec. 3.1, eqs. 1-6).

Feature maps are kept as ``(B, C, H, W)`` at 1/8 resolution; attention runs on tokens pooled to 1/32.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry import no_autocast


def masked_avg_pool(
    x: torch.Tensor, mask: torch.Tensor | None, k: int
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Eqs. 1-2, ``Avgpool``: average ``k x k`` cells of ``x`` (B, C, H, W), ignoring masked cells.

    Decision (READING_NOTES note 1): 1/8 -> 1/32 needs a factor 4, so ``k = 4`` (one 4x4 pool, stride 4).
    Returns the pooled map ``(B, C, H/k, W/k)`` and the pooled mask (a 1/32 cell is valid when any of its
    1/8 cells is), or None.
    """
    if mask is None:
        return F.avg_pool2d(x, k), None
    m = mask[:, None].to(x.dtype)
    num = F.avg_pool2d(x * m, k)
    den = F.avg_pool2d(m, k)
    return num / den.clamp_min(1.0 / (k * k)), den[:, 0] > 0


def attention_weights(
    q: torch.Tensor, k: torch.Tensor, mask: torch.Tensor | None = None, fp32_product: bool = False
) -> torch.Tensor:
    """The attention matrix of eq. 3, ``softmax(q k^T / sqrt(d))`` ``(..., N, M)``, softmax in fp32.

    ``q`` ``(..., N, d)``, ``k`` ``(..., M, d)``, ``mask`` broadcastable to ``(..., N, M)`` (True =
    attend; a fully masked row comes out uniform, never NaN). ``fp32_product``: also the product in
    fp32 (where the weights give positions, eq. 7); otherwise it runs in the inputs' dtype.
    """
    if fp32_product:
        q, k = q.float(), k.float()
    logits = ((q @ k.transpose(-1, -2)) * q.shape[-1] ** -0.5).float()
    if mask is not None:
        logits = logits.masked_fill(~mask, torch.finfo(logits.dtype).min)
    return logits.softmax(dim=-1)


def dot_product_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. 3, ``softmax(q k^T / sqrt(d)) v`` with a boolean key ``mask`` (True = attend), ``(..., N, d)``.

    PyTorch's fused kernel, except when training in bf16 / fp16 on a CPU: there its backward is 6x
    slower than the plain product (measured on 2 cores, the local attention's window shapes: 755 vs
    121 ms forward + backward; fused fp32 127 ms), so :func:`attention_weights` times ``v`` is used.
    """
    low = q.dtype in (torch.bfloat16, torch.float16)
    if not (low and q.device.type == "cpu" and torch.is_grad_enabled()):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    return attention_weights(q, k, mask).to(v.dtype) @ v


def channel_layer_norm(norm: nn.LayerNorm, x: torch.Tensor) -> torch.Tensor:
    """LayerNorm over the channel dimension of a ``(B, C, H, W)`` map."""
    return norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class MultiHeadAttention(nn.Module):
    """Vanilla dot-product attention (eq. 3) with query/key/value projections and an output merge.

    ``forward`` takes token sets ``(B, N, C)`` / ``(B, M, C)`` and a key mask ``(B, M)`` (True = valid).
    With ``need_weights`` it also returns the attention matrix averaged over heads, ``(B, N, M)``
    (Sec. 3.2.1, ``A_hat``), computed explicitly; otherwise PyTorch's fused kernel is used.
    """

    def __init__(self, dim: int, n_heads: int) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError("d_model must be divisible by n_heads")
        self.n_heads = n_heads
        self.q = nn.Linear(dim, dim, bias=False)
        self.k = nn.Linear(dim, dim, bias=False)
        self.v = nn.Linear(dim, dim, bias=False)
        self.merge = nn.Linear(dim, dim, bias=False)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return x.view(b, n, self.n_heads, c // self.n_heads).transpose(1, 2)

    def forward(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        key_mask: torch.Tensor | None = None,
        need_weights: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        q, k, v = self._split(self.q(x)), self._split(self.k(y)), self._split(self.v(y))
        attn_mask = None if key_mask is None else key_mask[:, None, None, :]
        if need_weights:
            # fp32 weights under autocast too: A_hat gives the flow's expected position (eq. 7); at 1/32
            # this matrix is small
            with no_autocast(q.device):
                weights = attention_weights(q, k, attn_mask, fp32_product=True)
            out = weights.to(v.dtype) @ v
            a_hat = weights.mean(dim=1)
        else:
            out = dot_product_attention(q, k, v, attn_mask)
            a_hat = None
        b, h, n, d = out.shape
        return self.merge(out.transpose(1, 2).reshape(b, n, h * d)), a_hat


class FeedForward(nn.Module):
    """Eq. 6: ``F_hat = F + LN(DWConv(F + MLP(m)))``.

    Decision (note 2): MLP = Linear(C, r C) -> GELU -> Linear(r C, C) applied per 1/8 cell; DWConv is a
    depth-wise ``k x k`` conv (k = 3); LN over channels.
    """

    def __init__(self, dim: int, mlp_ratio: float = 2.0, kernel: int = 3) -> None:
        super().__init__()
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Conv2d(dim, hidden, 1), nn.GELU(), nn.Conv2d(hidden, dim, 1))
        self.dwconv = nn.Conv2d(dim, dim, kernel, padding=kernel // 2, groups=dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, f: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """``f``, ``m``: ``(B, C, H, W)`` features and message at 1/8."""
        return f + channel_layer_norm(self.norm, self.dwconv(f + self.mlp(m)))


class GlobalAttention(nn.Module):
    """Eqs. 1-4: pool source/target to 1/32, attend, upsample the message back to 1/8."""

    def __init__(self, dim: int, n_heads: int, pool: int = 4) -> None:
        super().__init__()
        self.pool = pool
        self.attn = MultiHeadAttention(dim, n_heads)

    def forward(
        self,
        f_s: torch.Tensor,
        f_t: torch.Tensor,
        mask_s: torch.Tensor | None,
        mask_t: torch.Tensor | None,
        need_weights: bool = False,
    ) -> dict:
        """``f_s`` (B, C, H, W), ``f_t`` (B, C, Ht, Wt) at 1/8; masks (B, H, W) bool or None.

        Returns ``m_g`` (B, C, H, W), and with ``need_weights`` ``a_hat`` (B, N', M') at 1/32 and the
        1/32 masks ``mask_s32``/``mask_t32`` (B, H/4, W/4).
        """
        ps, mask_s32 = masked_avg_pool(f_s, mask_s, self.pool)
        pt, mask_t32 = masked_avg_pool(f_t, mask_t, self.pool)
        b, c, h, w = ps.shape
        key_mask = None if mask_t32 is None else mask_t32.flatten(1)
        m, a_hat = self.attn(
            ps.flatten(2).transpose(1, 2), pt.flatten(2).transpose(1, 2), key_mask, need_weights
        )
        m = m.transpose(1, 2).reshape(b, c, h, w)
        m_g = F.interpolate(m, size=f_s.shape[-2:], mode="bilinear", align_corners=False)  # eq. 4, Up
        return {
            "m_g": m_g,
            "a_hat": a_hat,
            "mask_s32": mask_s32,
            "mask_t32": mask_t32,
            "hw32_t": pt.shape[-2:],
        }


class SelfBlock(nn.Module):
    """Self-attention block: global attention of a feature map with itself at 1/32 + FFN (eq. 5)."""

    def __init__(self, dim: int, n_heads: int, pool: int, mlp_ratio: float, kernel: int) -> None:
        super().__init__()
        self.global_attn = GlobalAttention(dim, n_heads, pool)
        self.ffn = FeedForward(dim, mlp_ratio, kernel)

    def forward(self, f: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        return self.ffn(f, self.global_attn(f, f, mask, mask)["m_g"])
