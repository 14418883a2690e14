"""Coarse matching (Sec. 3.4): dual softmax + mutual nearest neighbour."""

import torch

from affineformer.model.matching import dual_softmax, erode_mask, mutual_nearest_matches, similarity_matrix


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
