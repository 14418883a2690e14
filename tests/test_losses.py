"""Each loss is ~0 (or at its analytic minimum) at the right answer, larger away from it, finite in
fp16 / bf16."""

from __future__ import annotations

import math

import pytest
import torch

from affineformer.errors import UserError
from affineformer.training.losses import (
    LossConfig,
    fine_loss,
    flow_loss,
    flow_nll,
    focal_loss,
    padding_weight,
    spatial_softmax_loss,
    total_loss,
)


def _one_hot_problem(B: int = 2, hw: tuple[int, int] = (3, 4)):
    """Permutation ground truth between two grids of the same size."""
    N = hw[0] * hw[1]
    gen = torch.Generator().manual_seed(0)
    perms = torch.stack([torch.randperm(N, generator=gen) for _ in range(B)])
    gt = torch.zeros(B, N, N, dtype=torch.bool)
    b_ids = torch.arange(B).repeat_interleave(N)
    i_ids = torch.arange(N).repeat(B)
    j_ids = perms.reshape(-1)
    gt[b_ids, i_ids, j_ids] = True
    return gt, b_ids, i_ids, j_ids


def test_focal_zero_at_answer_known_value_and_padding_ignored():
    gt, *_ = _one_hot_problem()
    assert focal_loss(gt.float(), gt).item() < 1e-10
    uniform = torch.full(gt.shape, 1.0 / gt.shape[-1])
    assert focal_loss(uniform, gt).item() > 1e-3
    # One positive entry at S = 0.5, one negative at S = 0.5: 2 * 0.25 * 0.25 * log 2.
    conf = torch.full((1, 1, 2), 0.5)
    gt1 = torch.tensor([[[True, False]]])
    assert focal_loss(conf, gt1).item() == pytest.approx(2 * 0.25 * 0.25 * math.log(2), rel=1e-5)
    # Garbage on padding entries changes nothing once they carry weight 0.
    mask0 = torch.ones(gt.shape[:2], dtype=torch.bool)
    mask1 = mask0.clone()
    mask1[:, -1] = False
    gt_pad = gt.clone()
    gt_pad[:, :, -1] = False
    conf_pad = gt_pad.float()
    conf_pad[:, :, -1] = 0.7
    weight = padding_weight(mask0, mask1)
    assert focal_loss(conf_pad, gt_pad, weight).item() < 1e-10
    assert focal_loss(conf_pad, gt_pad).item() > 1e-3


def test_spatial_softmax_zero_at_answer_and_analytic_uniform_value():
    hw = (3, 4)
    gt, b_ids, i_ids, j_ids = _one_hot_problem(hw=hw)
    peaked = gt.float() * 60.0
    assert spatial_softmax_loss(peaked, b_ids, i_ids, j_ids, hw).item() < 1e-10
    # A near miss (mass on the horizontal neighbour) costs less than a distant miss.
    b, i = torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long)
    j = torch.tensor([5])  # cell (x=1, y=1)
    near, far = torch.zeros(1, 1, 12), torch.zeros(1, 1, 12)
    near[0, 0, 6] = 60.0  # (2, 1): distance 1
    far[0, 0, 11] = 60.0  # (3, 2): squared distance 4 + 1
    assert spatial_softmax_loss(near, b, i, j, hw).item() == pytest.approx(1.0, abs=1e-6)
    assert spatial_softmax_loss(far, b, i, j, hw).item() == pytest.approx(5.0, abs=1e-5)
    # Uniform over a 2 x 2 grid: expected position (0.5, 0.5), ground truth cell 0 -> 0.5.
    sim = torch.zeros(1, 1, 4)
    assert spatial_softmax_loss(sim, b, i, torch.tensor([0]), (2, 2)).item() == pytest.approx(0.5)
    normalized = spatial_softmax_loss(sim, b, i, torch.tensor([0]), (2, 2), normalized=True)
    assert normalized.item() == pytest.approx(0.5 / 4)  # positions / max(H8, W8) = / 2
    # Padding columns (bottom row, filled with the dtype minimum) are excluded: expected (0.5, 0).
    mask1 = torch.tensor([[True, True, False, False]])
    sim_pad = torch.tensor([[[0.0, 0.0, torch.finfo(torch.float32).min, 0.0]]])
    loss = spatial_softmax_loss(sim_pad, b, i, torch.tensor([0]), (2, 2), mask1)
    assert loss.item() == pytest.approx(0.25)


def test_flow_nll_minimum_at_log_abs_error():
    d = torch.tensor([0.5, 2.0])
    gt = torch.zeros(1, 1, 1, 2)
    pred = d.view(1, 1, 1, 2)
    valid = torch.ones(1, 1, 1, dtype=torch.bool)
    w_opt = d.abs().log().view(1, 1, 1, 2).requires_grad_()
    s, n = flow_nll(pred, w_opt, gt, valid)
    assert n.item() == 1
    assert s.item() == pytest.approx(math.log(0.5) + math.log(2.0) + 1.0, abs=1e-6)
    (grad,) = torch.autograd.grad(s, w_opt)
    assert grad.abs().max().item() < 1e-6
    for delta in (-0.5, 0.5):
        worse, _ = flow_nll(pred, w_opt.detach() + delta, gt, valid)
        assert worse.item() > s.item() + 0.1
    # A perfect flow leaves only w_x + w_y; invalid cells do not count.
    exact, _ = flow_nll(gt, torch.full((1, 1, 1, 2), 0.3), gt, valid)
    assert exact.item() == pytest.approx(0.6)
    s_invalid, n_invalid = flow_nll(pred, w_opt.detach(), gt, torch.zeros_like(valid))
    assert s_invalid.item() == 0.0 and n_invalid.item() == 0


def test_flow_loss_averages_blocks_and_directions():
    gt = {
        "flow0": torch.zeros(1, 2, 2, 2), "valid0": torch.ones(1, 2, 2, dtype=torch.bool),
        "flow1": torch.zeros(1, 2, 2, 2), "valid1": torch.ones(1, 2, 2, dtype=torch.bool),
    }
    zero = torch.zeros(1, 2, 2, 2)
    block_a = {"flow0": zero, "log_sigma0": zero + 1.0, "flow1": zero, "log_sigma1": zero + 2.0}
    block_b = {"flow0": zero, "log_sigma0": zero + 3.0, "flow1": zero, "log_sigma1": zero + 4.0}
    # Per-cell loss = 2 w with a perfect flow: mean over the four (block, direction) maps = 2 * 2.5.
    assert flow_loss([block_a, block_b], gt).item() == pytest.approx(5.0)


def test_fine_loss_zero_at_answer_and_known_value():
    gt = torch.tensor([[0.25, -0.5], [0.0, 0.0], [0.9, 0.9]])
    valid = torch.tensor([True, True, False])
    assert fine_loss(gt, gt, valid).item() == 0.0
    pred = gt + torch.tensor([[0.3, 0.4], [0.0, 0.0], [5.0, 5.0]])
    assert fine_loss(pred, gt, valid).item() == pytest.approx(0.125)  # (0.25 + 0) / 2
    assert fine_loss(pred, gt, torch.zeros(3, dtype=torch.bool)).item() == 0.0


def _feats_and_gt(dtype=torch.float32):
    hw = (2, 4)
    gt, b_ids, i_ids, j_ids = _one_hot_problem(B=1, hw=hw)
    logits = torch.where(gt, 3.0, 0.0)
    conf = torch.softmax(logits, 1) * torch.softmax(logits, 2)
    flow_gt = {
        "flow0": torch.zeros(1, 1, 1, 2), "valid0": torch.ones(1, 1, 1, dtype=torch.bool),
        "flow1": torch.zeros(1, 1, 1, 2), "valid1": torch.ones(1, 1, 1, dtype=torch.bool),
    }
    z = torch.zeros(1, 1, 1, 2, dtype=dtype)
    flows = [{"flow0": z + 0.5, "log_sigma0": z.clone(), "flow1": z.clone(), "log_sigma1": z.clone()}]
    feats = {"conf_matrix": conf.to(dtype), "sim_matrix": logits.to(dtype), "flows": flows, "hw1_c": hw,
             "mask0_c": torch.ones(1, 8, dtype=torch.bool), "mask1_c": torch.ones(1, 8, dtype=torch.bool)}
    coarse_gt = {"conf_matrix_gt": gt, "b_ids": b_ids, "i_ids": i_ids, "j_ids": j_ids}
    fine = {"offset": torch.full((8, 2), 0.1, dtype=dtype), "offset_gt": torch.zeros(8, 2),
            "valid": torch.ones(8, dtype=torch.bool)}
    return feats, coarse_gt, flow_gt, fine


def test_total_loss_weights_and_switches():
    feats, coarse_gt, flow_gt, fine = _feats_and_gt()
    cfg = LossConfig(lambda_cs=5.0, lambda_flow=0.1)
    out = total_loss(cfg, feats, coarse_gt, flow_gt, fine)
    expected = out["loss_ce"] + out["loss_f"] + 5.0 * out["loss_cs"] + 0.1 * out["loss_flow"]
    assert out["loss"].item() == pytest.approx(expected.item())
    # w = 0, error 0.5 on both axes of direction 0 only: (2 * 0.5 * 0.5^2 + 0) / 2 cells.
    assert out["loss_flow"].item() == pytest.approx(0.125)
    assert out["loss_f"].item() == pytest.approx(0.02)
    fine_only = LossConfig(coarse=False, spatial_softmax=False, flow=False)
    only = total_loss(fine_only, feats, coarse_gt, None, fine)
    assert set(only) == {"loss", "loss_f"} and only["loss"].item() == pytest.approx(0.02)
    with pytest.raises(UserError):
        total_loss(LossConfig(coarse=False, fine=False, spatial_softmax=False, flow=False), feats, coarse_gt)
    with pytest.raises(UserError):
        LossConfig.from_dict({"lambda_cs": 1.0, "lamda_flow": 0.1})
    with pytest.raises(UserError):
        LossConfig(cs_units="pixels")


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_losses_finite_in_half_precision(dtype):
    feats, coarse_gt, flow_gt, fine = _feats_and_gt(dtype)
    # Extreme but legal half-precision inputs: exact 0/1 assignments, dtype-minimum padding logits,
    # very confident / very unsure log sigma.
    feats["conf_matrix"] = coarse_gt["conf_matrix_gt"].to(dtype)
    sim = feats["sim_matrix"].clone()
    sim[:, :, -1] = torch.finfo(dtype).min
    feats["sim_matrix"] = sim.requires_grad_()
    feats["flows"][0]["log_sigma0"] = torch.full((1, 1, 1, 2), -1000.0, dtype=dtype).requires_grad_()
    feats["flows"][0]["log_sigma1"] = torch.full((1, 1, 1, 2), 1000.0, dtype=dtype)
    feats["mask1_c"] = torch.ones(1, 8, dtype=torch.bool)
    feats["mask1_c"][:, -1] = False
    keep = coarse_gt["j_ids"] != 7
    coarse_gt = {**coarse_gt, **{k: coarse_gt[k][keep] for k in ("b_ids", "i_ids", "j_ids")}}
    coarse_gt["conf_matrix_gt"][:, :, -1] = False
    out = total_loss(LossConfig(), feats, coarse_gt, flow_gt, fine)
    for name, value in out.items():
        assert torch.isfinite(value), name
    grads = torch.autograd.grad(out["loss"], [feats["sim_matrix"], feats["flows"][0]["log_sigma0"]])
    assert all(torch.isfinite(g).all() for g in grads)
