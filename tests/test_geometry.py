"""Known answers for the pure geometry helpers of affineformer.geometry."""

from __future__ import annotations

import numpy as np
import torch

from affineformer.geometry import apply_homography, grid_to_pixel, homography_transfer_error, pixel_to_grid


def test_apply_homography_known_points_and_w():
    # x' = (2x + 1) / (0.5x + 1), y' = 3y / (0.5x + 1)
    H = np.array([[2.0, 0, 1], [0, 3, 0], [0.5, 0, 1]])
    p, w = apply_homography(H, np.array([[0.0, 1.0], [2.0, 2.0], [-2.0, 5.0]]))
    np.testing.assert_allclose(w, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(p[:2], [[1.0, 3.0], [2.5, 3.0]])
    assert not np.isfinite(p[2]).any()  # on the line sent to infinity


def test_homography_transfer_error_counts_and_infinity():
    H = np.array([[1.0, 0, 5], [0, 1, -2], [0, 0, 1]])  # translation by (5, -2)
    k0 = np.array([[0.0, 0.0], [10.0, 10.0], [3.0, 4.0]])
    k1 = k0 + [5.0, -2.0] + np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    np.testing.assert_allclose(homography_transfer_error(H, k0, k1), [0.0, 5.0, 0.0], atol=1e-12)
    Hinf = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])  # x = 0 goes to infinity
    pts = np.array([[0.0, 1.0], [1.0, 1.0]])
    err = homography_transfer_error(Hinf, pts, np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert err[0] == np.inf and err[1] == 0.0
    assert homography_transfer_error(H, k0[:0], k1[:0]).shape == (0,)


def test_grid_pixel_round_trip_and_cell_centre():
    g = torch.tensor([[0.0, 0.0], [3.0, 1.5]])
    np.testing.assert_allclose(grid_to_pixel(g, 8)[0].numpy(), [3.5, 3.5])  # centre of an 8x8 cell
    torch.testing.assert_close(pixel_to_grid(grid_to_pixel(g, 8), 8), g)


def test_clamp_to_image_keeps_points_on_pixel_centres():
    from affineformer.geometry import clamp_to_image

    pts = torch.tensor([[-3.0, 5.5], [130.0, -0.2], [64.25, 100.0]])
    expected = torch.tensor([[0.0, 5.5], [127.0, 0.0], [64.25, 95.0]])
    torch.testing.assert_close(clamp_to_image(pts, 96, 128), expected)
