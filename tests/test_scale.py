"""Scale search (affineformer.inference.scale): the bundled pair with image 1 zoomed x2 more (x2.8 in
all, with the pair's own 11 degrees) is lost by the default and matched by the search, in both
directions, with keypoints in the images' own frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affineformer import Matcher
from affineformer.errors import UserError
from affineformer.geometry import apply_homography
from affineformer.inference.scale import FACTORS, candidates
from test_layout import ASSETS

ZOOM = 2.0


def test_candidates_start_with_the_pair_as_it_is():
    c = candidates((0.5, 0.3))
    assert c[0] == (1.0, 1.0)
    assert set(c[1:]) == {(0.5, 1.0), (0.3, 1.0), (1.0, 0.5), (1.0, 0.3)}
    assert len(candidates()) == 1 + 2 * len(FACTORS)


@pytest.fixture(scope="module")
def zoomed():
    """Image 0, image 1 zoomed by :data:`ZOOM` about its centre, and the homography 0 -> zoomed 1."""
    a = cv2.imread(str(ASSETS / "sample0.jpg"), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(ASSETS / "sample1.jpg"), cv2.IMREAD_GRAYSCALE)
    H = np.loadtxt(ASSETS / "sample_H_0to1.txt")
    h, w = b.shape
    x0, y0 = (w - w / ZOOM) / 2, (h - h / ZOOM) / 2
    # pixel centres: zoomed u <- x = x0 - 0.5 + (u + 0.5) / ZOOM
    Z = np.array([[ZOOM, 0, -ZOOM * (x0 - 0.5) - 0.5], [0, ZOOM, -ZOOM * (y0 - 0.5) - 0.5], [0, 0, 1.0]])
    return a, cv2.warpPerspective(b, Z, (w, h), flags=cv2.INTER_LINEAR), Z @ H


def _correct(res, H: np.ndarray) -> int:
    err = np.linalg.norm(apply_homography(H, res.keypoints0.astype(np.float64))[0] - res.keypoints1, axis=1)
    return int((err < 3.0).sum())


def test_default_loses_the_zoomed_pair(zoomed):
    a, bz, H = zoomed
    assert _correct(Matcher().match(a, bz), H) < 50


@pytest.mark.parametrize("swap", [False, True], ids=["zoom-in", "zoom-out"])
def test_search_matches_the_zoomed_pair(zoomed, swap):
    a, bz, H = zoomed
    m = Matcher(scale="search")
    if swap:  # the zoomed view first: the search must reduce image 0
        res, H = m.match(bz, a), np.linalg.inv(H)
        assert m._best_scales(m.load(bz), m.load(a))[0] < 1.0
    else:
        res = m.match(a, bz)
        assert m._best_scales(m.load(a), m.load(bz))[1] < 1.0
    n = _correct(res, H)
    assert n >= 1000 and n >= 0.95 * len(res)


def test_unknown_scale_mode_is_one_line():
    with pytest.raises(UserError, match="scale must be one of"):
        Matcher(scale="pyramid")


def test_zoom_benchmark_draws_close_far_pairs_both_ways():
    """``synthetic-zoom``: x3-x4 in on even pairs, out on odd ones (the local scale of H at the centre)."""
    from affineformer.cli import build_parser
    from affineformer.evaluation.benchmarks import build_benchmark
    from affineformer.evaluation.synthetic import ZOOM_RANGE

    args = build_parser().parse_args(["eval", "homography", "--benchmark", "synthetic-zoom"])
    assert args.benchmark == "synthetic-zoom"
    bench = build_benchmark("homography", "synthetic-zoom", None, 4)
    for key in range(4):
        pair = bench.load(key)
        h, w = pair.image0.shape
        c = np.array([[(w - 1) / 2, (h - 1) / 2]])
        J = np.stack([apply_homography(pair.H_0to1, c + d)[0][0] - apply_homography(pair.H_0to1, c)[0][0]
                      for d in ([1e-3, 0], [0, 1e-3])], 1) / 1e-3
        zoom = np.sqrt(abs(np.linalg.det(J)))
        lo, hi = ZOOM_RANGE
        if key % 2 == 0:
            assert 0.8 * lo <= zoom <= 1.2 * hi  # perspective moves the local scale a little
        else:
            assert 0.8 / hi <= zoom <= 1.2 / lo
