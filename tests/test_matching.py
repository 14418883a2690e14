"""Coarse matching (Sec. 3.4): dual softmax + mutual nearest neighbour."""

import torch

from affineformer.model.matching import (
    dual_logsumexp,
    dual_softmax,
    erode_mask,
    mutual_nearest_matches,
    similarity_matrix,
)


def test_planted_permutation_is_recovered():
    g = torch.Generator().manual_seed(0)
    n, c = 48, 32
    f0 = torch.nn.functional.normalize(torch.randn(2, n, c, generator=g), dim=-1) * c**0.5
    perm = torch.stack([torch.randperm(n, generator=g) for _ in range(2)])
    f1 = torch.empty_like(f0)
    for b in range(2):
        f1[b, perm[b]] = f0[b] + 0.05 * torch.randn(n, c, generator=g)
    sim = similarity_matrix(f0, f1, temperature=10.0)
    conf = dual_softmax(sim)
    assert torch.allclose(conf, sim.softmax(1) * sim.softmax(2), atol=1e-6)
    mt = mutual_nearest_matches(conf, 0.2, (6, 8), (6, 8))
    assert mt["i_ids"].numel() == 2 * n
    for b in range(2):
        sel = mt["b_ids"] == b
        assert torch.equal(mt["j_ids"][sel], perm[b][mt["i_ids"][sel]])
    assert torch.all(mt["scores"] > 0.2)


def test_masks_threshold_and_border():
    n = 64  # 8 x 8 grid
    f = torch.eye(n)[None] * 8.0
    mask = torch.ones(1, 8, 8, dtype=torch.bool)
    mask[:, :, 6:] = False  # padded columns
    m = mask.flatten(1)
    sim = similarity_matrix(f, f, 10.0, m, m)
    conf = dual_softmax(sim, m, m)
    assert torch.isfinite(conf).all() and float(conf[~(m[:, :, None] & m[:, None, :])].abs().max()) == 0.0
    mt = mutual_nearest_matches(conf, 0.2, (8, 8), (8, 8), m, m)
    assert mt["i_ids"].numel() == 48 and torch.equal(mt["i_ids"], mt["j_ids"])
    mt = mutual_nearest_matches(conf, 0.2, (8, 8), (8, 8), m, m, border_rm=1)
    rows, cols = mt["i_ids"] // 8, mt["i_ids"] % 8
    assert mt["i_ids"].numel() == 6 * 4 and rows.min() == 1 and rows.max() == 6 and cols.max() == 4
    assert mutual_nearest_matches(conf, 0.999, (8, 8), (8, 8), m, m)["i_ids"].numel() == 0
    capped = mutual_nearest_matches(conf, 0.2, (8, 8), (8, 8), m, m, max_matches=5)
    assert capped["i_ids"].numel() == 5


def test_erode_mask():
    mask = torch.ones(1, 5, 5, dtype=torch.bool)
    assert erode_mask(mask, 1)[0].sum() == 9
    assert erode_mask(mask, 2)[0].sum() == 1


def test_dual_softmax_is_finite_in_half_precision_inputs():
    f0 = (torch.randn(1, 16, 8) * 50).half()
    sim = similarity_matrix(
        f0, f0, 10.0, torch.ones(1, 16, dtype=torch.bool), torch.ones(1, 16, dtype=torch.bool)
    )
    assert sim.dtype == torch.float32 and torch.isfinite(dual_softmax(sim)).all()


def test_inplace_dual_softmax_equals_out_of_place():
    g = torch.Generator().manual_seed(3)
    sim = torch.randn(2, 20, 30, generator=g) * 5
    m0 = torch.ones(2, 20, dtype=torch.bool)
    m1 = torch.ones(2, 30, dtype=torch.bool)
    m1[1, 25:] = False
    ref = dual_softmax(
        sim.masked_fill(~(m0[:, :, None] & m1[:, None, :]), torch.finfo(sim.dtype).min), m0, m1
    )
    buf = sim.masked_fill(~(m0[:, :, None] & m1[:, None, :]), torch.finfo(sim.dtype).min)
    out = dual_softmax(buf, m0, m1, inplace=True)
    assert out.data_ptr() == buf.data_ptr() and torch.allclose(out, ref, atol=1e-6)


def test_dual_logsumexp_equals_torch_on_blocks_that_do_not_divide_the_rows():
    torch.manual_seed(0)
    sim = torch.randn(2, 150, 77) * 20.0
    sim[0, :, :5] = torch.finfo(torch.float32).min  # masked columns, as similarity_matrix writes them
    lse_r, lse_c = dual_logsumexp(sim, chunk=64)
    torch.testing.assert_close(lse_r, torch.logsumexp(sim, 2, keepdim=True))
    torch.testing.assert_close(lse_c, torch.logsumexp(sim, 1, keepdim=True))
    # the in-place dual softmax built on it equals the autograd one
    torch.testing.assert_close(dual_softmax(sim.clone(), inplace=True), dual_softmax(sim))


def test_fused_maxima_equal_those_of_the_dense_assignment():
    """dual_softmax_maxima (inference) gives the maxima, and so the matches, of the dense dual softmax,
    masked pairs included."""
    from affineformer.model.matching import assignment_maxima, dual_softmax_maxima

    torch.manual_seed(1)
    f0, f1 = torch.randn(2, 130, 32), torch.randn(2, 90, 32)
    f1[:, :40] = f0[:, :40] + 0.05 * torch.randn(2, 40, 32)  # 40 true matches per pair
    m0, m1 = torch.ones(2, 130, dtype=torch.bool), torch.ones(2, 90, dtype=torch.bool)
    m0[1, 120:], m1[1, 80:] = False, False
    sim = similarity_matrix(f0, f1, 10.0, m0, m1)
    conf = dual_softmax(sim, m0, m1)
    dense = assignment_maxima(conf)
    fused = dual_softmax_maxima(sim.clone(), chunk=32)
    torch.testing.assert_close(fused[0], dense[0])
    assert torch.equal(fused[1], dense[1])
    torch.testing.assert_close(fused[2], dense[2])
    a = mutual_nearest_matches(conf, 0.1, (10, 13), (9, 10), m0, m1)
    b = mutual_nearest_matches(fused, 0.1, (10, 13), (9, 10), m0, m1)
    assert len(a["i_ids"]) >= 60
    for k in a:
        assert torch.equal(a[k], b[k]) if k != "scores" else torch.allclose(a[k], b[k])
