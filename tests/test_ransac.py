"""The one home of RANSAC (affineformer.ransac): known models recovered exactly despite outliers, one
behaviour on degenerate input for every model, clear errors for bad options."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from affineformer import ransac
from affineformer.errors import UserError
from affineformer.evaluation import metrics
from affineformer.geometry import apply_homography

K0 = np.array([[520.0, 0, 320], [0, 510, 240], [0, 0, 1]])
K1 = np.array([[480.0, 0, 300], [0, 470, 250], [0, 0, 1]])


def rotation(axis, deg: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return cv2.Rodrigues(axis / np.linalg.norm(axis) * np.radians(deg))[0]


def two_views(n: int, seed: int = 0):
    """Points of a 3-D scene seen by two cameras with known relative pose ``T`` (4, 4)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-2, -1.5, 4], [2, 1.5, 9], (n, 3))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation([0.1, 1, 0.05], 12.0), [1.6, 0.1, 0.3]
    p0 = X @ K0.T
    p1 = (X @ T[:3, :3].T + T[:3, 3]) @ K1.T
    return p0[:, :2] / p0[:, 2:], p1[:, :2] / p1[:, 2:], T


def planar(T: np.ndarray, n: int = 200, outliers: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    k0 = rng.uniform([0, 0], [640, 480], (n, 2))
    k1 = apply_homography(T, k0)[0]
    k1[:outliers] = rng.uniform([0, 0], [640, 480], (outliers, 2))  # 20 % gross outliers
    return k0, k1


C, S = 1.2 * np.cos(0.6), 1.2 * np.sin(0.6)
TRANSFORMS = {
    "similarity": np.array([[C, -S, 40.0], [S, C, -25.0], [0.0, 0.0, 1.0]]),
    "affine": np.array([[1.3, 0.2, 12.0], [-0.1, 0.8, 30.0], [0.0, 0.0, 1.0]]),
    "homography": np.array([[0.9, 0.1, 20.0], [-0.05, 1.1, 5.0], [2e-4, -1e-4, 1.0]]),
}


@pytest.mark.parametrize("model", sorted(TRANSFORMS))
def test_transforms_are_recovered_exactly_with_their_inliers(model):
    T = TRANSFORMS[model]
    k0, k1 = planar(T)
    fit = ransac.fit(k0, k1, model, 1.0, confidence=0.999, max_iters=2000)
    assert fit is not None
    np.testing.assert_allclose(fit.matrix / fit.matrix[2, 2], T, rtol=1e-6, atol=1e-6)
    assert fit.inliers[40:].all() and not fit.inliers[:40].any()
    assert fit.R is None and fit.t is None


@pytest.mark.parametrize(("estimator", "max_error"), [("opencv", 2.0), ("poselib", 0.5)])
def test_essential_matrix_recovers_the_pose_with_outliers(estimator, max_error):
    # OpenCV keeps the best minimal-sample model (no refinement): ~1 degree at 0.1 px noise here;
    # PoseLib's LO-RANSAC refines on the inliers and is an order of magnitude closer.
    if estimator == "poselib" and not ransac.poselib_available():
        pytest.skip("poselib not installed")
    k0, k1, T = two_views(300)
    rng = np.random.default_rng(1)
    k0, k1 = k0 + rng.normal(0, 0.1, k0.shape), k1 + rng.normal(0, 0.1, k1.shape)
    k1[:60] = rng.uniform([0, 0], [640, 480], (60, 2))  # 20 % outliers
    fit = ransac.fit(k0, k1, "essential", 0.5, 0.99999, K0=K0, K1=K1, estimator=estimator)
    assert fit is not None and fit.matrix.shape == (3, 3)
    assert metrics.pose_error(T, fit.R, fit.t) < max_error
    assert fit.inliers[60:].mean() > 0.9 and fit.inliers[:60].mean() < 0.2
    # E = [t]x R up to scale: the epipolar constraint holds on the inliers
    x0 = np.c_[(k0[60:] - K0[:2, 2]) / K0[[0, 1], [0, 1]], np.ones(240)]
    x1 = np.c_[(k1[60:] - K1[:2, 2]) / K1[[0, 1], [0, 1]], np.ones(240)]
    E = fit.matrix / np.linalg.norm(fit.matrix)
    assert np.median(np.abs(np.einsum("ni,ij,nj->n", x1, E, x0))) < 1e-3


def test_fundamental_matrix_satisfies_the_epipolar_constraint():
    k0, k1, _ = two_views(150, seed=2)
    k1 = k1.copy()
    k1[:20] += 40.0
    fit = ransac.fit(k0, k1, "fundamental", 0.5, 0.9999, 10000)
    assert fit is not None and not fit.inliers[:20].any() and fit.inliers[20:].mean() > 0.97
    F = fit.matrix / np.linalg.norm(fit.matrix)
    x0, x1 = np.c_[k0[20:], np.ones(130)], np.c_[k1[20:], np.ones(130)]
    assert np.abs(np.einsum("ni,ij,nj->n", x1, F, x0)).max() < 1e-3


@pytest.mark.parametrize("model", ransac.MODELS)
def test_degenerate_input_gives_none_for_every_model(model):
    """Too few matches, all points identical, all on one line: None (or a finite model on the line),
    never an exception."""
    kw = {"K0": K0, "K1": K1} if model == "essential" else {}
    n = ransac.MIN_MATCHES[model]
    k0, k1, _ = two_views(n - 1)
    assert ransac.fit(k0, k1, model, 1.0, **kw) is None
    same = np.tile([[100.0, 120.0]], (40, 1))
    assert ransac.fit(same, same + 3.0, model, 1.0, **kw) is None
    line = np.stack([np.linspace(0, 600, 50), np.linspace(10, 400, 50)], 1)
    fit = ransac.fit(line, line + [5.0, 0.0], model, 1.0, **kw)
    assert fit is None or np.isfinite(fit.matrix).all()
    assert ransac.fit(np.zeros((0, 2)), np.zeros((0, 2)), model, 1.0, **kw) is None


def test_bad_options_are_user_errors():
    k0, k1, _ = two_views(50)
    with pytest.raises(UserError, match="unknown geometry"):
        ransac.fit(k0, k1, "projective", 1.0)
    with pytest.raises(UserError, match="unknown estimator"):
        ransac.fit(k0, k1, "homography", 1.0, estimator="magsac")
    with pytest.raises(UserError, match="positive"):
        ransac.fit(k0, k1, "homography", 0.0)
    with pytest.raises(UserError, match="K1"):
        ransac.fit(k0, k1, "essential", 1.0, K0=K0)
    with pytest.raises(UserError, match="K0 must be"):
        ransac.fit(k0, k1, "essential", 1.0, K0=np.eye(2), K1=K1)
    with pytest.raises(UserError, match="poselib"):
        ransac.fit(k0, k1, "fundamental", 1.0, estimator="poselib")
    with pytest.raises(ValueError, match="inconsistent"):
        ransac.fit(k0, k1[:-1], "homography", 1.0)


def test_poselib_homography_estimator():
    if not ransac.poselib_available():
        pytest.skip("poselib not installed")
    rng = np.random.default_rng(0)
    H_gt = TRANSFORMS["homography"]
    p0 = rng.uniform([0, 0], [640, 480], (200, 2))
    p1 = apply_homography(H_gt, p0)[0] + rng.normal(0, 0.3, (200, 2))
    p1[:40] = rng.uniform([0, 0], [640, 480], (40, 2))
    for estimator in ("opencv", "poselib"):
        fit = ransac.fit(p0, p1, "homography", 3.0, 0.99999, estimator=estimator)
        assert metrics.corner_error(fit.matrix, H_gt, 640, 480) < 1.0
