"""Rotation search (affineformer.inference.rotation): exact point maps of quarter turns, and the
sample pair with image 1 turned by 90, 180 and 270 degrees matched as well as upright."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affineformer import Matcher
from affineformer.errors import UserError
from affineformer.inference.rotation import rotated_points, unrotated_points
from test_layout import ASSETS


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_quarter_turn_point_maps_follow_rot90(k):
    w, h = 7, 4
    img = np.zeros((h, w))
    img[3, 5] = 1.0
    y, x = np.argwhere(np.rot90(img, k) == 1.0)[0]
    np.testing.assert_allclose(rotated_points([[5, 3]], k, w, h)[0], [x, y])
    pts = np.array([[0.0, 0.0], [6.0, 3.0], [2.25, 1.5]])
    np.testing.assert_allclose(unrotated_points(rotated_points(pts, k, w, h), k, w, h), pts)


@pytest.fixture(scope="module")
def sample():
    a = cv2.imread(str(ASSETS / "sample0.jpg"), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(ASSETS / "sample1.jpg"), cv2.IMREAD_GRAYSCALE)
    return a, b, np.loadtxt(ASSETS / "sample_H_0to1.txt")


def _correct(res, H, k, w, h) -> int:
    """Matches within 3 px of the sample's homography, in the frame of image 1 turned by ``k``."""
    if len(res) == 0:
        return 0
    truth = rotated_points(cv2.perspectiveTransform(res.keypoints0[None].astype(np.float64), H)[0], k, w, h)
    return int((np.linalg.norm(truth - res.keypoints1, axis=1) < 3.0).sum())


def test_search_matches_turned_pairs_like_the_upright_one(sample):
    """The bundled pair at 320 px (``max_size``), image 1 turned by 90 / 180 / 270 degrees: with the
    search at least 80 % of the upright pair's correct matches; without it, next to none (what the
    README states)."""
    a, b, H = sample
    h, w = b.shape
    plain = Matcher("light", device="cpu", max_size=320)
    search = Matcher("light", device="cpu", max_size=320, rotation="search")
    upright = _correct(plain.match(a, b), H, 0, w, h)
    assert upright > 300
    for k in (1, 2, 3):
        turned = np.ascontiguousarray(np.rot90(b, k))
        res = search.match(a, turned)
        assert res.turn1 == (4 - k) % 4 and res.image_size1 == turned.shape[::-1]
        assert _correct(res, H, k, w, h) >= 0.8 * upright
        assert _correct(plain.match(a, turned), H, k, w, h) < 0.1 * upright
    assert search.match(a, b).turn1 == 0
    with pytest.raises(UserError, match="rotation must be one of"):
        Matcher("light", weights=None, device="cpu", rotation="spin")


def test_rotated_homography_split_covers_every_rotation():
    """``synthetic-rotated``: the rotation of the homographies' linear part at the image centre spans
    the whole circle (more than half the pairs beyond 45 degrees), and the split has its own name."""
    from affineformer.evaluation.benchmarks import build_benchmark
    from affineformer.inference.prewarp import jacobian

    bench = build_benchmark("homography", "synthetic-rotated", None, 12)
    assert bench.name == "synthetic-rotated" and len(bench) == 12
    angles = []
    for key in bench.keys:
        p = bench.load(key)
        J = jacobian(p.H_0to1, np.array([(p.image0.shape[1] - 1) / 2, (p.image0.shape[0] - 1) / 2]))
        angles.append(np.degrees(np.arctan2(J[1, 0] - J[0, 1], J[0, 0] + J[1, 1])))
        assert p.name.startswith("synthetic-rotated/")
    angles = np.abs(angles)
    assert np.mean(angles > 45) > 0.5 and angles.max() > 120
