"""Known-answer tests of the ground truth (planes with known depth and pose, known homographies)."""

from __future__ import annotations

import torch

from affineformer.training.supervision import (
    coarse_ground_truth,
    fine_ground_truth,
    flow_ground_truth,
    warp_points,
    warp_points_depth,
)

F, CX, CY = 100.0, 31.5, 31.5


def _K(batch: int = 1) -> torch.Tensor:
    K = torch.tensor([[F, 0.0, CX], [0.0, F, CY], [0.0, 0.0, 1.0]])
    return K.expand(batch, 3, 3).clone()


def _pose(t: tuple[float, float, float]) -> torch.Tensor:
    T = torch.eye(4)
    T[:3, 3] = torch.tensor(t)
    return T


def plane_batch(h: int, w: int, depth0: float, t_0to1: tuple[float, float, float], depth1=None) -> dict:
    """A fronto-parallel plane at ``depth0`` seen by camera 0; camera 1 translated (``X1 = X0 + t``)."""
    T = _pose(t_0to1)
    d1 = depth1 if depth1 is not None else torch.full((h, w), depth0 + t_0to1[2])
    return {
        "image0": torch.zeros(1, 1, h, w), "image1": torch.zeros(1, 1, h, w),
        "mask0": torch.ones(1, h, w, dtype=torch.bool), "mask1": torch.ones(1, h, w, dtype=torch.bool),
        "depth0": torch.full((1, h, w), depth0), "depth1": d1[None],
        "K0": _K(), "K1": _K(), "T_0to1": T[None], "T_1to0": torch.linalg.inv(T)[None],
    }


def homography_batch(H: torch.Tensor, h: int = 64, w: int = 64) -> dict:
    return {
        "image0": torch.zeros(1, 1, h, w), "image1": torch.zeros(1, 1, h, w),
        "mask0": torch.ones(1, h, w, dtype=torch.bool), "mask1": torch.ones(1, h, w, dtype=torch.bool),
        "H_0to1": H[None].float(),
    }


def _pairs(gt: dict) -> set[tuple[int, int, int]]:
    return set(zip(gt["b_ids"].tolist(), gt["i_ids"].tolist(), gt["j_ids"].tolist(), strict=True))


def test_depth_warp_forward_motion_known_pixels():
    # Plane at 10 m, camera 1 moved 5 m forward: the plane is at 5 m, image offsets from the
    # principal point double.
    batch = plane_batch(64, 64, 10.0, (0.0, 0.0, -5.0))
    pts = torch.tensor([[31.5, 31.5], [41.5, 21.5], [0.0, 0.0]])
    b = torch.zeros(3, dtype=torch.long)
    warped, valid = warp_points(batch, pts, b, src=0)
    expected = torch.tensor([[31.5, 31.5], [51.5, 11.5], [-31.5, -31.5]])
    torch.testing.assert_close(warped, expected, atol=1e-4, rtol=0)
    assert valid.tolist() == [True, True, False]  # the corner leaves the image
    back, valid_back = warp_points(batch, warped[:2], b[:2], src=1)
    torch.testing.assert_close(back, pts[:2], atol=1e-4, rtol=0)
    assert valid_back.all()


def test_coarse_gt_translated_plane_shifts_one_cell():
    # f * tx / Z = 100 * 0.8 / 10 = 8 px to the right = one coarse cell.
    batch = plane_batch(64, 64, 10.0, (0.8, 0.0, 0.0))
    gt = coarse_ground_truth(batch, (8, 8), (8, 8))
    expected = {(0, r * 8 + c, r * 8 + c + 1) for r in range(8) for c in range(7)}
    assert _pairs(gt) == expected
    assert gt["conf_matrix_gt"].sum().item() == 56
    assert gt["matches0"][0, 7].item() == -1  # last column leaves image 1
    assert gt["matches1"][0, 0].item() == -1  # first column of image 1 is not seen by image 0
    assert gt["matches1"][0, 1].item() == 0


def test_coarse_gt_homography_scale_is_mutual_only_on_odd_cells():
    # Image 1 is image 0 at half scale (x1 + 0.5 = (x0 + 0.5) / 2 in the pixel-centre convention).
    H = torch.tensor([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
    gt = coarse_ground_truth(homography_batch(H), (8, 8), (8, 8))
    # Centre 8c + 3.5 -> 4c + 1.5, in cell c // 2; the centre 8j + 3.5 of cell j of image 1 goes back
    # to 16j + 7.5, in cell 2j + 1. So only odd cells of image 0 are mutual.
    expected = {(0, (2 * r + 1) * 8 + 2 * c + 1, r * 8 + c) for r in range(4) for c in range(4)}
    assert _pairs(gt) == expected


def test_occlusion_rejects_points_behind_a_closer_surface():
    # Identity motion; in image 1 a closer object (5 m) covers columns 16..31, the plane is at 10 m.
    depth1 = torch.full((64, 64), 10.0)
    depth1[:, 16:32] = 5.0
    depth1[:, 48:64] = 11.0  # 10 % depth error: still consistent
    batch = plane_batch(64, 64, 10.0, (0.0, 0.0, 0.0), depth1=depth1)
    pts = torch.tensor([[20.0, 10.0], [40.0, 10.0], [50.0, 10.0]])
    _, valid = warp_points_depth(
        pts, torch.zeros(3, dtype=torch.long), batch["depth0"], batch["depth1"], batch["K0"], batch["K1"],
        batch["T_0to1"],
    )
    assert valid.tolist() == [False, True, True]
    gt = coarse_ground_truth(batch, (8, 8), (8, 8))
    cols = (gt["i_ids"] % 8).unique().tolist()
    assert cols == [0, 1, 4, 5, 6, 7]  # cells in columns 2 and 3 are occluded
    assert torch.equal(gt["i_ids"], gt["j_ids"])


def test_padding_and_mask_cells_never_match():
    # Image 64 x 48 on a 1/8 grid padded to 8 x 8 (the model pads to a multiple of 32): rows 6-7 are
    # padding. The dataset mask also removes the right half of image 1.
    batch = homography_batch(torch.eye(3), h=48, w=64)
    batch["mask1"][:, :, 32:] = False
    mask_c = torch.zeros(1, 8, 8, dtype=torch.bool)
    mask_c[:, :6] = True
    gt = coarse_ground_truth(batch, (8, 8), (8, 8), mask_c.view(1, -1), mask_c.view(1, -1))
    expected = {(0, r * 8 + c, r * 8 + c) for r in range(6) for c in range(4)}
    assert _pairs(gt) == expected
    # Without the coarse masks, the out-of-image padding cells are still rejected by the warp.
    gt_nomask = coarse_ground_truth(batch, (8, 8), (8, 8))
    assert _pairs(gt_nomask) == expected
    # A coarse mask alone (cell flagged invalid although the image is fine) also removes the match.
    mask_c[0, 0, 0] = False
    gt_cell = coarse_ground_truth(batch, (8, 8), (8, 8), mask_c.view(1, -1), mask_c.view(1, -1))
    assert _pairs(gt_cell) == expected - {(0, 0, 0)}


def test_batched_pairs_use_their_own_geometry():
    shift = torch.tensor([[1.0, 0.0, 16.0], [0.0, 1.0, 8.0], [0.0, 0.0, 1.0]])
    b0, b1 = homography_batch(torch.eye(3)), homography_batch(shift)
    batch = {k: torch.cat([b0[k], b1[k]]) for k in b0}
    gt = coarse_ground_truth(batch, (8, 8), (8, 8))
    pairs = _pairs(gt)
    assert {p for p in pairs if p[0] == 0} == {(0, i, i) for i in range(64)}
    assert {p for p in pairs if p[0] == 1} == {
        (1, r * 8 + c, (r + 1) * 8 + c + 2) for r in range(7) for c in range(6)
    }


def test_flow_gt_translation_in_target_coarse_grid_units():
    shift = torch.tensor([[1.0, 0.0, 16.0], [0.0, 1.0, -8.0], [0.0, 0.0, 1.0]])
    flow = flow_ground_truth(homography_batch(shift, 64, 96), (8, 12), (8, 12))
    assert flow["flow0"].shape == (1, 2, 3, 2) and flow["valid0"].shape == (1, 2, 3)
    # 1/32 cell (row r, col c) centre: (32 c + 15.5, 32 r + 15.5) -> + (16, -8) px -> 1/8 grid coords.
    for r in range(2):
        for c in range(3):
            expected = torch.tensor([(32 * c + 31.5 - 3.5) / 8, (32 * r + 7.5 - 3.5) / 8])
            if c < 2:
                assert flow["valid0"][0, r, c]
                torch.testing.assert_close(flow["flow0"][0, r, c], expected)
            else:  # x = 95.5 + 16 leaves the 96 px wide image
                assert not flow["valid0"][0, r, c]
            back = torch.tensor([(32 * c + -0.5 - 3.5) / 8, (32 * r + 23.5 - 3.5) / 8])
            torch.testing.assert_close(flow["flow1"][0, r, c], back)  # x = -0.5 is still pixel 0
            assert flow["valid1"][0, r, c]


def test_fine_gt_offsets_and_window_limit():
    shift = torch.tensor([[1.0, 0.0, 5.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]])
    batch = homography_batch(shift)
    kp0 = torch.tensor([[11.5, 11.5], [11.5, 11.5], [11.5, 11.5]])
    c1 = torch.tensor([[19.5, 11.5], [11.5, 11.5], [27.5, 11.5]])  # GT cell, its left neighbour, far
    offset, valid = fine_ground_truth(batch, torch.zeros(3, dtype=torch.long), kp0, c1, radius=4.0)
    torch.testing.assert_close(offset[0], torch.tensor([-0.75, -0.5]))
    torch.testing.assert_close(offset[1], torch.tensor([1.25, -0.5]))
    assert valid.tolist() == [True, False, False]
    # The coarse GT picks exactly the cell whose centre yields the in-window offset.
    gt = coarse_ground_truth(batch, (8, 8), (8, 8))
    i = 1 * 8 + 1
    assert gt["matches0"][0, i].item() == 1 * 8 + 2


def _gt_all(batch: dict, hw: tuple[int, int]) -> tuple[dict, dict, torch.Tensor, torch.Tensor]:
    from affineformer.model.refinement import cell_centers_px

    coarse = coarse_ground_truth(batch, hw, hw, dense=False)
    flow = flow_ground_truth(batch, hw, hw)
    kp0 = cell_centers_px(coarse["i_ids"], hw[1])
    c1 = cell_centers_px(coarse["j_ids"], hw[1])
    offset, valid = fine_ground_truth(batch, coarse["b_ids"], kp0, c1)
    return coarse, flow, offset, valid


def test_ground_truth_under_bf16_autocast_equals_fp32():
    """Training under bf16-mixed must see the fp32 targets: identical coarse matches, fine and flow
    targets within 1e-3 px, on a rendered 3-D scene (depth path) and a homography, at 832 x 640."""
    from affineformer.data import build_dataset

    s = build_dataset("synthetic", length=1, seed=3, size=(832, 640), difficulty=0.8)[0]
    depth = {k: (v[None] if torch.is_tensor(v) else v) for k, v in s.items()}
    H = torch.tensor([[0.9, 0.12, 40.0], [-0.08, 1.1, 12.0], [1e-4, -5e-5, 1.0]])
    for batch in (depth, homography_batch(H, 640, 832)):
        hw = (640 // 8, 832 // 8)
        ref = _gt_all(batch, hw)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = _gt_all(batch, hw)
        assert len(ref[0]["i_ids"]) > 1000
        assert _pairs(ref[0]) == _pairs(low[0])
        assert torch.equal(ref[3], low[3])
        assert float((ref[2] - low[2]).abs().max()) * 4.0 < 1e-3  # offsets are in units of R = 4 px
        for k in ("flow0", "flow1"):
            assert low[1][k].dtype == torch.float32
            assert float((ref[1][k] - low[1][k]).abs().max()) * 8.0 < 1e-3  # 1/8-grid units
