"""Known-answer tests of the piece-wise affine field (Sec. 3.2.2 and the supplement)."""

import math

import torch

from affineformer.geometry import grid_coordinates
from affineformer.model.affine_field import (
    apply_affine,
    compose_affine,
    decompose_affine,
    fit_affine_field,
    regularize_affine,
    select_most_certain,
    window_view,
)


def _known_field(h=8, w=12, l=4, seed=0):
    """A different random affine per window and the flow it induces on the 1/8 grid."""
    g = torch.Generator().manual_seed(seed)
    hw, ww = h // l, w // l
    lin = torch.eye(2) + 0.3 * torch.randn(1, hw, ww, 2, 2, generator=g)
    t = 5 * torch.randn(1, hw, ww, 2, generator=g)
    aff = torch.cat([lin, t[..., None]], -1)
    src = grid_coordinates(h, w)
    pts = window_view(src[None], l)  # (1, hw, ww, l*l, 2)
    dst_w = apply_affine(aff, pts)
    # scatter back to a (1, h, w, 2) map
    dst = dst_w.reshape(1, hw, ww, l, l, 2).transpose(2, 3).reshape(1, h, w, 2)
    return aff, src, dst


def test_window_view_groups_cells_of_each_window():
    src = grid_coordinates(8, 8)[None]
    win = window_view(src, 4)
    assert win.shape == (1, 2, 2, 16, 2)
    # window (row 1, col 0) holds x in 0..3 and y in 4..7
    assert set(win[0, 1, 0, :, 0].tolist()) == {0, 1, 2, 3}
    assert set(win[0, 1, 0, :, 1].tolist()) == {4, 5, 6, 7}


def test_fit_recovers_known_affine_exactly():
    aff, src, dst = _known_field()
    weight = torch.ones(1, 2, 3, 16)
    est = fit_affine_field(src, dst, weight, 4, regularize=False)
    assert torch.allclose(est, aff, atol=1e-3)


def test_fit_with_half_the_points_still_exact():
    aff, src, dst = _known_field(seed=3)
    weight = select_most_certain(torch.rand(1, 8, 12, generator=torch.Generator().manual_seed(1)), 4, 0.5)
    assert torch.all(weight.sum(-1) == 8)
    est = fit_affine_field(src, dst, weight, 4, regularize=False)
    assert torch.allclose(est, aff, atol=1e-3)


def test_top_half_selection_ignores_planted_outliers():
    aff, src, dst = _known_field(seed=5)
    g = torch.Generator().manual_seed(2)
    # 6 of the 16 cells of every window are outliers (fewer than half, so the top half can avoid them)
    win = torch.zeros(1, 2, 3, 16, dtype=torch.bool)
    for r in range(2):
        for c in range(3):
            win[0, r, c, torch.randperm(16, generator=g)[:6]] = True
    outliers = win.reshape(1, 2, 3, 4, 4).transpose(2, 3).reshape(1, 8, 12)
    assert torch.equal(window_view(outliers, 4), win)
    corrupted = dst + outliers[..., None] * 40 * torch.randn(1, 8, 12, 2, generator=g)
    uncertainty = torch.where(
        outliers, torch.full_like(outliers, 5.0, dtype=torch.float), torch.rand(1, 8, 12, generator=g)
    )
    weight = select_most_certain(uncertainty, 4, 0.5)
    picked = window_view(outliers, 4) & (weight > 0)
    assert not picked.any()
    est = fit_affine_field(src, corrupted, weight, 4, regularize=False)
    assert torch.allclose(est, aff, atol=1e-3)
    naive = fit_affine_field(src, corrupted, torch.ones_like(weight), 4, regularize=False)
    assert (naive - aff).abs().max() > 1.0  # the outliers do matter without the selection


def test_invalid_cells_are_never_selected():
    valid = torch.ones(1, 4, 4, dtype=torch.bool)
    valid[0, :2] = False
    weight = select_most_certain(torch.zeros(1, 4, 4), 4, 0.5, valid)
    sel = weight.reshape(4, 4) > 0  # window order is row-major: rows 0,1 are invalid
    assert not sel[:2].any() and sel[2:].all()


def test_decomposition_recomposes_to_input():
    g = torch.Generator().manual_seed(0)
    lin = torch.randn(1000, 2, 2, generator=g)
    theta, sx, sy, m = decompose_affine(lin)
    assert torch.allclose(compose_affine(theta, sx, sy, m), lin, atol=1e-4)
    # a pure rotation + scale is read back as such
    ang = torch.tensor(0.7)
    rot = torch.tensor([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]]) * 2.0
    th, a, b, sh = decompose_affine(rot)
    assert (
        torch.allclose(th, ang)
        and torch.allclose(a, torch.tensor(2.0))
        and torch.allclose(b, torch.tensor(2.0))
    )
    assert abs(float(sh)) < 1e-6


def test_regularization_clamps_hold():
    g = torch.Generator().manual_seed(1)
    lin = 3 * torch.randn(5000, 2, 2, generator=g)
    reg = regularize_affine(lin)
    theta, sx, sy, m = decompose_affine(reg)
    eps = 1e-4
    assert torch.all(theta.abs() <= math.pi / 3 + eps)
    assert torch.all((sx >= 0.5 - eps) & (sx <= 4 + eps))
    assert torch.all((sy >= 0.5 - eps) & (sy <= 4 + eps))
    assert torch.all(m.abs() <= 0.5 + eps)
    # an affine already inside the bounds is unchanged
    ok = compose_affine(torch.tensor([0.3]), torch.tensor([1.5]), torch.tensor([0.8]), torch.tensor([0.2]))
    assert torch.allclose(regularize_affine(ok), ok, atol=1e-5)


def test_regularized_fit_keeps_centroid_mapping():
    # a window whose flow is a 10x zoom: the scale is clamped to 4 but the centroid still maps to the
    # flow's centroid (translation recomputed after regularization)
    src = grid_coordinates(4, 4)
    dst = (src - 1.5) * 10 + torch.tensor([20.0, 30.0])
    aff = fit_affine_field(src, dst[None], torch.ones(1, 1, 1, 16), 4, regularize=True)
    assert torch.allclose(aff[0, 0, 0, :, :2], 4 * torch.eye(2), atol=1e-4)
    centre = apply_affine(aff[0, 0, 0], torch.tensor([[1.5, 1.5]]))
    assert torch.allclose(centre, torch.tensor([[20.0, 30.0]]), atol=1e-4)
