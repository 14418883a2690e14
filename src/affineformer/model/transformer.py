"""The interleaved self/cross attention blocks (paper Fig. 2, Sec. 3.1-3.3).

A cross block runs, for a source map ``F_s`` against a target map ``F_t``:
global attention at 1/32 (eqs. 1-4) -> intermediate flow from its attention matrix (eq. 7) ->
piece-wise affine field from the 50 % most certain flow points (eqs. 8-12 + supplement) ->
affine-deformable local attention at 1/8 (Sec. 3.2.3) -> selective fusion (eq. 13) -> FFN (eq. 6).
Both directions are computed in one batched call when the two images have the same size.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry import grid_coordinates
from .affine_field import fit_affine_field, select_most_certain, translation_field
from .attention import FeedForward, GlobalAttention, SelfBlock
from .config import ModelConfig
from .flow import FlowHead
from .fusion import SelectiveFusion
from .local_attention import DeformableLocalAttention, border_windows
from .tracing import exporting


def upsample_flow(u: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear upsampling of a ``(B, h, w, 2)`` field from 1/32 to 1/8 (Sec. 3.2.1, last sentence)."""
    x = F.interpolate(u.permute(0, 3, 1, 2), size=size, mode="bilinear", align_corners=False)
    return x.permute(0, 2, 3, 1)


class CrossBlock(nn.Module):
    """Cross attention block with global + affine-deformable local branches."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.d_model
        self.global_attn = GlobalAttention(c, cfg.n_heads, cfg.pool)
        self.flow_head = FlowHead(c, cfg.flow_hidden, cfg.pool)
        if cfg.use_local_attention:
            self.local_attn = DeformableLocalAttention(c, cfg.n_heads, cfg.window, cfg.patch_factor)
            if cfg.use_selective_fusion:
                self.fusion = SelectiveFusion()
        self.ffn = FeedForward(c, cfg.mlp_ratio, cfg.dwconv_kernel)

    def forward(
        self, f_s: torch.Tensor, f_t: torch.Tensor, mask_s: torch.Tensor | None, mask_t: torch.Tensor | None
    ) -> tuple[torch.Tensor, dict]:
        """``f_s`` (B, C, H, W), ``f_t`` (B, C, Ht, Wt); masks (B, H, W) bool or None.

        Returns the updated source map and a dict with ``flow`` (B, H/4, W/4, 2) in target 1/8-grid
        coordinates, ``log_sigma`` (same shape), and, when the local branch is on, ``affine``
        (B, H/l, W/l, 2, 3) and ``fusion`` (B, H, W) (the local weight ``p2``).
        """
        cfg = self.cfg
        g = self.global_attn(f_s, f_t, mask_s, mask_t, need_weights=True)
        h32, w32 = g["m_g"].shape[-2] // cfg.pool, g["m_g"].shape[-1] // cfg.pool
        u, log_sigma = self.flow_head(g["a_hat"], (h32, w32), tuple(g["hw32_t"]))
        info = {"flow": u, "log_sigma": log_sigma}
        if not cfg.use_local_attention:
            return self.ffn(f_s, g["m_g"]), info
        h, w = f_s.shape[-2:]
        # Decision: the flow steers the sampling but is detached there (as ASpanFormer does): the flow
        # head learns from L_flow only and sigma keeps its probabilistic meaning.
        u8 = upsample_flow(u.detach(), (h, w))
        w8 = upsample_flow(log_sigma.detach(), (h, w))
        sigma8 = w8.exp()
        src = grid_coordinates(h, w, device=f_s.device)
        sel = select_most_certain(sigma8.sum(-1), cfg.window, cfg.top_ratio, mask_s)
        if cfg.use_affine:
            aff = fit_affine_field(
                src,
                u8,
                sel,
                cfg.window,
                regularize=cfg.use_affine_regularization,
                scale_range=cfg.scale_range,
                shear_range=cfg.shear_range,
                rotation_range=cfg.rotation_range,
            )
        else:
            aff = translation_field(src, u8, sel, cfg.window)
        m_l, empty = self.local_attn(f_s, f_t, aff, mask_t)
        info["affine"] = aff
        if cfg.use_selective_fusion:
            border = border_windows(aff, cfg.window, mask_t, tuple(f_t.shape[-2:])) | empty
            border = border.repeat_interleave(cfg.window, 1).repeat_interleave(cfg.window, 2)
            m, p2 = self.fusion(g["m_g"], m_l, sigma8, border)
        else:
            # Ablation row "local attention" without selective fusion: plain average of the two messages.
            m = 0.5 * (g["m_g"] + m_l)
            p2 = torch.full((f_s.shape[0], h, w), 0.5, device=f_s.device)
        info["fusion"] = p2
        return self.ffn(f_s, m), info


def _pairwise(fn, a: torch.Tensor, b: torch.Tensor, ma, mb):
    """Run ``fn(src, tgt, mask_src, mask_tgt)`` in both directions, batched when shapes allow."""
    if not exporting() and a.shape == b.shape and (ma is None) == (mb is None):
        bsz = a.shape[0]
        out, info = fn(
            torch.cat([a, b]),
            torch.cat([b, a]),
            None if ma is None else torch.cat([ma, mb]),
            None if mb is None else torch.cat([mb, ma]),
        )
        split = {k: (v[:bsz], v[bsz:]) for k, v in info.items()}
        return out[:bsz], out[bsz:], split
    out0, info0 = fn(a, b, ma, mb)
    out1, info1 = fn(b, a, mb, ma)
    return out0, out1, {k: (info0[k], info1[k]) for k in info0}


class AttentionStack(nn.Module):
    """``n_blocks`` interleaved (self block, cross block) pairs: 4 (full) or 2 (light)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.self_blocks = nn.ModuleList(
            SelfBlock(cfg.d_model, cfg.n_heads, cfg.pool, cfg.mlp_ratio, cfg.dwconv_kernel)
            for _ in range(cfg.n_blocks)
        )
        self.cross_blocks = nn.ModuleList(CrossBlock(cfg) for _ in range(cfg.n_blocks))

    def forward(
        self, f0: torch.Tensor, f1: torch.Tensor, mask0: torch.Tensor | None, mask1: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, list[dict]]:
        """``f0`` (B, C, H0, W0), ``f1`` (B, C, H1, W1) at 1/8. Returns updated maps and per cross block a
        dict with keys ``flow0``, ``log_sigma0``, ``affine0``, ``fusion0`` (image 0 -> 1) and ``...1``."""
        infos = []
        for sb, cb in zip(self.self_blocks, self.cross_blocks, strict=True):
            if not exporting() and f0.shape == f1.shape and (mask0 is None) == (mask1 is None):
                bsz = f0.shape[0]
                both = sb(torch.cat([f0, f1]), None if mask0 is None else torch.cat([mask0, mask1]))
                f0, f1 = both[:bsz], both[bsz:]
            else:
                f0, f1 = sb(f0, mask0), sb(f1, mask1)
            f0, f1, info = _pairwise(cb, f0, f1, mask0, mask1)
            infos.append({f"{k}{i}": v[i] for k, v in info.items() for i in (0, 1)})
        return f0, f1, infos
