"""Reads of feature maps at continuous positions (affineformer.model.sampling): known answers on maps
that are linear in x and y, where bilinear interpolation is exact."""

from __future__ import annotations

import torch

from affineformer.model.sampling import patch_offsets, sample_map, sample_points, sample_windows


def ramp(b: int = 2, h: int = 6, w: int = 9) -> torch.Tensor:
    """(B, 3, H, W): channel 0 = x, channel 1 = y, channel 2 = 100 * batch index + 1."""
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32),
                            indexing="ij")
    maps = [torch.stack([xs, ys, torch.full_like(xs, 100.0 * i + 1)]) for i in range(b)]
    return torch.stack(maps).contiguous(memory_format=torch.channels_last)


def test_patch_offsets_are_a_centred_row_major_grid():
    off = patch_offsets(3)
    assert off.tolist()[:4] == [[-1.0, -1.0], [0.0, -1.0], [1.0, -1.0], [-1.0, 0.0]]
    assert torch.equal(patch_offsets(4).mean(0), torch.zeros(2))


def test_points_read_their_own_batch_element_exactly_inside_and_fade_to_zero_outside():
    feat = ramp()
    pos = torch.tensor([[[2.25, 3.5], [0.0, 0.0], [8.0, 5.0]], [[4.6, 1.1], [-0.5, 2.0], [8.5, 5.0]]])
    b_ids = torch.tensor([1, 0])
    out = sample_points(feat, b_ids, pos)  # (2, 3, 3)
    torch.testing.assert_close(out[0, :, :2], pos[0])  # interior and corner taps: exact coordinates
    torch.testing.assert_close(out[0, :, 2], torch.full((3,), 101.0))  # batch element 1
    torch.testing.assert_close(out[1, 0], torch.tensor([4.6, 1.1, 1.0]))
    # half a cell beyond the map: half of the border value (zeros outside), like grid_sample
    torch.testing.assert_close(out[1, 1], torch.tensor([0.0, 1.0, 0.5]))
    torch.testing.assert_close(out[1, 2], torch.tensor([4.0, 2.5, 0.5]))


def test_windows_equal_grid_sample_reads():
    torch.manual_seed(0)
    feat = torch.randn(3, 16, 10, 12).contiguous(memory_format=torch.channels_last)
    b_ids = torch.tensor([2, 0, 2, 1])
    centers = torch.tensor([[0.3, 0.2], [5.5, 4.25], [11.2, 9.9], [6.0, -0.7]])
    win = sample_windows(feat, b_ids, centers, 5)  # (4, 25, 16)
    pos = centers[:, None] + patch_offsets(5)
    for k in range(4):
        ref = sample_map(feat[b_ids[k] : b_ids[k] + 1], pos[k][None, None])[0, :, 0].T  # (25, 16)
        torch.testing.assert_close(win[k], ref, atol=1e-5, rtol=1e-5)
    assert sample_windows(feat, b_ids[:0], centers[:0], 5).shape == (0, 25, 16)


def test_reads_far_outside_a_map_never_reach_its_neighbour_in_the_stack():
    """Several maps are read in one stacked call: a window two or more cells beyond a map's bottom or
    top edge reads zeros, not the next map (whose values are large here)."""
    feat = torch.zeros(3, 2, 4, 5)
    feat[1] = 1000.0
    pos = torch.tensor([[[2.0, 3.0 + 2.5]], [[2.0, -2.5]], [[2.0, 3.5]], [[1.0, 1.0]]])  # (K=4, P=1, 2)
    out = sample_points(feat, torch.tensor([0, 2, 0, 1]), pos)[:, 0, 0]
    assert out.tolist() == [0.0, 0.0, 0.0, 1000.0]


def test_window_ready_maps_read_the_same_windows_to_the_bit():
    """``window_ready`` (the track refinement's cached fine maps): an fp32 channels-last copy of a
    single map, whose window reads equal those of the planar map in fp32 bit for bit (inside, on the
    border and outside; from bf16 and fp32 maps); a batch of several maps is returned as it is."""
    from affineformer.model.sampling import window_ready

    torch.manual_seed(0)
    centers = torch.tensor([[0.3, 0.2], [5.5, 4.25], [11.2, 9.9], [6.0, -0.7], [40.0, 3.0]])
    b_ids = torch.zeros(len(centers), dtype=torch.long)
    for dtype in (torch.float32, torch.bfloat16):
        planar = torch.randn(1, 16, 10, 12).to(dtype)
        ready = window_ready(planar)
        assert ready.dtype == torch.float32 and ready.is_contiguous(memory_format=torch.channels_last)
        assert not planar.is_contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            assert torch.equal(sample_windows(ready, b_ids, centers, 5),
                               sample_windows(planar.float(), b_ids, centers, 5))
    batch = torch.randn(2, 16, 10, 12)
    assert window_ready(batch) is batch
