"""Piece-wise affine field from the intermediate flow (paper Sec. 3.2.2, eqs. 8-12, and the
supplement's "Regularizing Affine Estimation", eqs. S4-S8).

An affine ``A`` is a ``(..., 2, 3)`` tensor mapping source 1/8-grid coordinates ``x`` to target
1/8-grid coordinates ``A[..., :2] @ x + A[..., 2]``. All functions are pure and run in fp32.
"""

from __future__ import annotations

import torch

from ..geometry import no_autocast


def window_view(x: torch.Tensor, l: int) -> torch.Tensor:
    """``(B, H, W, ...)`` -> ``(B, H/l, W/l, l*l, ...)``: group non-overlapping ``l x l`` windows."""
    b, h, w = x.shape[:3]
    rest = x.shape[3:]
    x = x.reshape(b, h // l, l, w // l, l, *rest)
    x = x.transpose(2, 3)
    return x.reshape(b, h // l, w // l, l * l, *rest)


def select_most_certain(
    uncertainty: torch.Tensor, l: int, ratio: float = 0.5, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Supplement: "pick top 50% points w.r.t. flow uncertainty within each local patch".

    Args:
        uncertainty: ``(B, H, W)`` scalar uncertainty per 1/8 cell (we use ``sigma_x + sigma_y``,
            the same quantity as the fusion score of eq. 13).
        l: window size; ratio: fraction kept (``ceil(ratio * l * l)`` points per window).
        valid: optional ``(B, H, W)`` bool; invalid cells are never selected.
    Returns:
        ``(B, H/l, W/l, l*l)`` float weights in {0, 1}.
    """
    u = window_view(uncertainty.float(), l)
    if valid is not None:
        u = u.masked_fill(~window_view(valid, l), float("inf"))
    k = max(1, int(-(-ratio * l * l // 1)))
    idx = u.topk(k, dim=-1, largest=False).indices
    sel = torch.zeros_like(u).scatter_(-1, idx, 1.0)
    if valid is not None:
        sel = sel * window_view(valid, l).float()
    return sel


def inverse_2x2(m: torch.Tensor) -> torch.Tensor:
    """Closed-form inverse of ``(..., 2, 2)`` matrices (cheaper than a batched LAPACK call)."""
    a, b, c, d = m[..., 0, 0], m[..., 0, 1], m[..., 1, 0], m[..., 1, 1]
    det = a * d - b * c
    inv = torch.stack([torch.stack([d, -b], -1), torch.stack([-c, a], -1)], -2)
    return inv / det[..., None, None]


def decompose_affine(lin: torch.Tensor, eps: float = 1e-8) -> tuple[torch.Tensor, ...]:
    """Eqs. S4-S8: ``lin = R(theta) @ [[1, m], [0, 1]] @ diag(s_x, s_y)``.

    Args: ``lin`` ``(..., 2, 2)``. Returns ``theta, s_x, s_y, m`` each ``(...)``.
    Decisions: ``theta = atan2(a21, a11)`` (the paper's ``arctan(a21/a11)`` loses the quadrant and
    would not recompose when ``a11 < 0``); ``s_y`` keeps its sign (the paper's ``|.|`` cannot recompose a
    reflection); a negative ``s_y`` (a mirrored patch, impossible between two views of the visible side
    of a surface) is then clamped to the lower scale bound by :func:`regularize_affine`.
    """
    a11, a12, a21, a22 = lin[..., 0, 0], lin[..., 0, 1], lin[..., 1, 0], lin[..., 1, 1]
    theta = torch.atan2(a21, a11)
    c, s = theta.cos(), theta.sin()
    s_x = torch.sqrt(a11 * a11 + a21 * a21)
    s_y = a22 * c - a12 * s
    s_y_safe = torch.where(s_y.abs() < eps, torch.full_like(s_y, eps), s_y)
    m = (a12 * c + a22 * s) / s_y_safe
    return theta, s_x, s_y, m


def compose_affine(
    theta: torch.Tensor, s_x: torch.Tensor, s_y: torch.Tensor, m: torch.Tensor
) -> torch.Tensor:
    """Inverse of :func:`decompose_affine`: ``(...)`` factors -> ``(..., 2, 2)``."""
    c, s = theta.cos(), theta.sin()
    # R @ [[s_x, m s_y], [0, s_y]]
    row0 = torch.stack([c * s_x, c * m * s_y - s * s_y], dim=-1)
    row1 = torch.stack([s * s_x, s * m * s_y + c * s_y], dim=-1)
    return torch.stack([row0, row1], dim=-2)


def regularize_affine(
    lin: torch.Tensor,
    scale_range=(0.5, 4.0),
    shear_range=(-0.5, 0.5),
    rotation_range=(-1.0471975511965976, 1.0471975511965976),
) -> torch.Tensor:
    """Supplement: clamp scales to [0.5, 4], shear to [-0.5, 0.5], rotation to [-pi/3, pi/3]; recompose."""
    theta, s_x, s_y, m = decompose_affine(lin)
    theta = theta.clamp(*rotation_range)
    s_x = s_x.clamp(*scale_range)
    s_y = s_y.clamp(*scale_range)
    m = m.clamp(*shear_range)
    return compose_affine(theta, s_x, s_y, m)


def fit_affine_field(
    src: torch.Tensor,
    dst: torch.Tensor,
    weight: torch.Tensor,
    l: int,
    regularize: bool = True,
    eps: float = 1e-4,
    min_points: float = 3.0,
    **ranges,
) -> torch.Tensor:
    """Eqs. 8-12: one least-squares affine per ``l x l`` window from point pairs ``src -> dst``.

    Decision (READING_NOTES note 4): eq. 9 and eq. 12 as printed are inconsistent (sign of the
    translation, a typo ``x_hat' = y_hat - a13``). We centre both point sets on their (weighted) means,
    solve the 2x2 linear part on the centred sets, ``lin = (sum d x^T)(sum x x^T)^-1`` (eq. 10 in matrix
    form), optionally regularize it, and set the translation to ``mean(dst) - lin @ mean(src)`` so that
    the window's centroid maps onto the flow's centroid also after regularization.

    Args:
        src: ``(B, H, W, 2)`` or ``(H, W, 2)`` source coordinates; dst: ``(B, H, W, 2)`` flow targets.
        weight: ``(B, H/l, W/l, l*l)`` point weights (e.g. from :func:`select_most_certain`).
        eps: Tikhonov term on the normal matrix; windows with less than ``min_points`` total weight get
            an identity linear part (the fit is undetermined there).
    Returns:
        ``(B, H/l, W/l, 2, 3)`` affine field.
    """
    with no_autocast(dst.device):
        dst = dst.float()
        if src.dim() == 3:
            src = src.unsqueeze(0).expand_as(dst)
        xs = window_view(src.float(), l)  # (B, h, w, P, 2)
        xd = window_view(dst, l)
        wt = weight.float().unsqueeze(-1)  # (B, h, w, P, 1)
        wsum = wt.sum(-2).clamp_min(1e-6)  # (B, h, w, 1)
        mean_s = (wt * xs).sum(-2) / wsum
        mean_d = (wt * xd).sum(-2) / wsum
        cs, cd = xs - mean_s.unsqueeze(-2), xd - mean_d.unsqueeze(-2)
        sxx = torch.einsum("...pi,...pj->...ij", wt * cs, cs)  # sum x x^T  (B, h, w, 2, 2)
        sdx = torch.einsum("...pi,...pj->...ij", wt * cd, cs)  # sum d x^T
        sxx = sxx + eps * torch.eye(2, device=sxx.device)
        lin = sdx @ inverse_2x2(sxx)
        ok = (wsum[..., 0] >= min_points)[..., None, None]
        lin = torch.where(ok, lin, torch.eye(2, device=lin.device).expand_as(lin))
        if regularize:
            lin = regularize_affine(lin, **ranges)
        t = mean_d - (lin @ mean_s.unsqueeze(-1)).squeeze(-1)
        return torch.cat([lin, t.unsqueeze(-1)], dim=-1)


def translation_field(src: torch.Tensor, dst: torch.Tensor, weight: torch.Tensor, l: int) -> torch.Tensor:
    """Ablation "rectangular patches": identity linear part, translation = weighted mean flow offset.

    Same shapes as :func:`fit_affine_field`.
    """
    with no_autocast(dst.device):
        dst = dst.float()
        if src.dim() == 3:
            src = src.unsqueeze(0).expand_as(dst)
        wt = weight.float().unsqueeze(-1)
        off = (wt * (window_view(dst, l) - window_view(src.float(), l))).sum(-2) / wt.sum(-2).clamp_min(1e-6)
        eye = torch.eye(2, device=dst.device).expand(*off.shape[:-1], 2, 2)
        return torch.cat([eye, off.unsqueeze(-1)], dim=-1)


def apply_affine(aff: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """``aff`` (..., 2, 3), ``pts`` (..., P, 2) -> (..., P, 2), in fp32 (also under autocast)."""
    with no_autocast(aff.device):
        aff, pts = aff.float(), pts.float()
        return pts @ aff[..., :2].transpose(-1, -2) + aff[..., 2].unsqueeze(-2)
