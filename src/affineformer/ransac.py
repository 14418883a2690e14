"""Robust two-view geometry: the one home of every RANSAC fit of the package.

The matcher (``Matcher.match(geometry=...)``), the prewarp of the matcher layer and the evaluation
protocols all fit their models here, through OpenCV's RANSAC (or PoseLib's LO-RANSAC where asked).

One behaviour for every model and caller:

- inputs are ``(K, 2)`` pixel arrays of the two images (``keypoints0[i] <-> keypoints1[i]``);
- fewer distinct correspondences than the model's minimal sample (:data:`MIN_MATCHES`), an OpenCV or
  PoseLib failure (``cv2.error`` is caught once, in :func:`_opencv`), no model, a non-finite or
  singular model: the fit returns ``None``, never raises;
- bad *options* (unknown model or estimator, a non-positive threshold, missing or malformed
  intrinsics) raise :class:`~affineformer.errors.UserError`.

Thresholds are in pixels. For the essential matrix the points are K-normalised and the threshold is
divided by the mean focal length of both cameras (the LoFTR-family protocol, ``PROTOCOLS.md``).
Iteration and confidence defaults are OpenCV's own; callers pass their protocol's values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import UserError
from .geometry import normalize_keypoints, skew

#: Models :func:`fit` knows; the first three map image-0 pixels to image-1 pixels.
MODELS = ("similarity", "affine", "homography", "fundamental", "essential")
ESTIMATORS = ("opencv", "poselib")
#: Fewest distinct correspondences each model is fitted from (its minimal sample).
MIN_MATCHES = {"similarity": 2, "affine": 3, "homography": 4, "fundamental": 8, "essential": 5}


@dataclass(frozen=True)
class Fit:
    """A fitted model.

    Attributes:
        matrix: ``(3, 3)`` float64: the transform ``x1 ~ T x0`` (similarity, affine, homography; the
            affine ones with last row ``0 0 1``), ``F`` or ``E`` (``x1^T F x0 = 0``).
        inliers: ``(K,)`` bool RANSAC inlier mask.
        R, t: relative pose ``X1 = R X0 + t`` with ``|t| = 1`` (essential only).
    """

    matrix: np.ndarray
    inliers: np.ndarray
    R: np.ndarray | None = None
    t: np.ndarray | None = None


def as_points(keypoints0: Any, keypoints1: Any) -> tuple[np.ndarray, np.ndarray]:
    """Both match arrays as float64 ``(K, 2)``; ValueError when their lengths differ."""
    p0 = np.asarray(keypoints0, dtype=np.float64).reshape(-1, 2)
    p1 = np.asarray(keypoints1, dtype=np.float64).reshape(-1, 2)
    if len(p0) != len(p1):
        raise ValueError(f"inconsistent match arrays: {len(p0)} and {len(p1)} points")
    return p0, p1


def enough_distinct(p0: np.ndarray, p1: np.ndarray, n: int) -> bool:
    """Whether there are at least ``n`` distinct correspondences."""
    if len(p0) < n:
        return False
    return len(np.unique(np.concatenate([p0, p1], axis=1), axis=0)) >= n


def check_intrinsics(K: Any, name: str) -> np.ndarray:
    """``K`` as a float64 ``(3, 3)`` pinhole matrix; UserError when missing or malformed."""
    if K is None:
        raise UserError(f"geometry 'essential' needs camera intrinsics {name} (3x3)")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise UserError(f"{name} must be a 3x3 intrinsics matrix with positive focal lengths")
    return K


def _opencv(function, *args, **kwargs):
    """Call an OpenCV estimator; ``None`` where OpenCV raises (degenerate input)."""
    import cv2

    try:
        return function(*args, **kwargs)
    except cv2.error:
        return None


def _import_poselib():
    try:
        import poselib
    except ImportError as exc:
        raise UserError("the poselib estimator needs PoseLib: pip install poselib") from exc
    return poselib


def poselib_available() -> bool:
    """True when the optional ``poselib`` package imports."""
    try:
        _import_poselib()
    except UserError:
        return False
    return True


def _check_options(model: str, estimator: str, threshold_px: float) -> None:
    if model not in MODELS:
        raise UserError(f"unknown geometry {model!r}; choose one of {', '.join(MODELS)}")
    if estimator not in ESTIMATORS:
        raise UserError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    if estimator == "poselib" and model not in ("homography", "essential"):
        raise UserError(f"the poselib estimator fits a homography or an essential matrix, not {model!r}")
    if not threshold_px > 0:
        raise UserError(f"RANSAC threshold must be positive, got {threshold_px}")


def fit(
    keypoints0: Any,
    keypoints1: Any,
    model: str,
    threshold_px: float,
    confidence: float = 0.99,
    max_iters: int | None = None,
    K0: Any = None,
    K1: Any = None,
    estimator: str = "opencv",
) -> Fit | None:
    """Fit ``model`` (one of :data:`MODELS`) to the matches by RANSAC; ``None`` where it cannot be fitted.

    Args:
        keypoints0, keypoints1: ``(K, 2)`` matched pixels.
        threshold_px: inlier threshold in pixels (reprojection error for the transforms, epipolar
            distance for F and E).
        confidence: RANSAC confidence. max_iters: iteration cap (None: the estimator's default).
        K0, K1: ``(3, 3)`` intrinsics in the same pixels (essential only).
        estimator: "opencv" or "poselib" (homography and essential only).
    """
    _check_options(model, estimator, threshold_px)
    if model == "essential":
        K0, K1 = check_intrinsics(K0, "K0"), check_intrinsics(K1, "K1")
    p0, p1 = as_points(keypoints0, keypoints1)
    if not enough_distinct(p0, p1, MIN_MATCHES[model]):
        return None
    if estimator == "poselib":
        out = _fit_poselib(p0, p1, model, threshold_px, confidence, max_iters, K0, K1)
    elif model == "essential":
        out = _fit_essential_opencv(p0, p1, K0, K1, threshold_px, confidence, max_iters)
    else:
        out = _fit_opencv(p0, p1, model, threshold_px, confidence, max_iters)
    if out is None or not np.all(np.isfinite(out.matrix)) or out.matrix.shape != (3, 3):
        return None
    if model in ("similarity", "affine", "homography") and abs(np.linalg.det(out.matrix)) < 1e-12:
        return None
    return out


def _fit_opencv(p0, p1, model, threshold_px, confidence, max_iters) -> Fit | None:
    import cv2

    common = {"ransacReprojThreshold": threshold_px, "confidence": confidence}
    if max_iters is not None:
        common["maxIters"] = int(max_iters)
    if model == "homography":
        res = _opencv(cv2.findHomography, p0, p1, method=cv2.RANSAC, **common)
    elif model == "fundamental":
        res = _opencv(cv2.findFundamentalMat, p0, p1, method=cv2.FM_RANSAC, **common)
    else:
        estimate = cv2.estimateAffinePartial2D if model == "similarity" else cv2.estimateAffine2D
        res = _opencv(estimate, p0, p1, method=cv2.RANSAC, **common)
        if res is not None and res[0] is not None:
            res = (np.vstack([res[0], [0.0, 0.0, 1.0]]), res[1])
    if res is None or res[0] is None or res[1] is None:
        return None
    return Fit(matrix=np.asarray(res[0], dtype=np.float64), inliers=res[1].reshape(-1) > 0)


def _fit_essential_opencv(p0, p1, K0, K1, threshold_px, confidence, max_iters) -> Fit | None:
    """OpenCV's five-point RANSAC on K-normalised points, then ``recoverPose``: when OpenCV returns
    several stacked solutions, the one with most points in front of both cameras is kept."""
    import cv2

    focal = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    n0, n1 = normalize_keypoints(p0, K0), normalize_keypoints(p1, K1)
    eye = np.eye(3)
    options = {"prob": confidence, "threshold": threshold_px / focal}
    if max_iters is not None:
        options["maxIters"] = int(max_iters)
    res = _opencv(cv2.findEssentialMat, n0, n1, eye, method=cv2.RANSAC, **options)
    if res is None:
        return None
    E, mask = res
    if E is None or mask is None or E.size == 0 or E.shape[0] % 3 != 0 or not np.isfinite(E).all():
        return None
    best, best_n = None, 0
    for E_i in np.split(E, E.shape[0] // 3):
        pose = _opencv(cv2.recoverPose, E_i, n0, n1, eye, mask=mask.copy())
        if pose is not None and pose[0] > best_n:
            best_n = int(pose[0])
            best = Fit(matrix=E_i, inliers=mask.reshape(-1) > 0, R=pose[1], t=pose[2].reshape(3))
    return best


def _fit_poselib(p0, p1, model, threshold_px, confidence, max_iters, K0, K1) -> Fit | None:
    """PoseLib's LO-RANSAC (minimal solvers, local optimisation, bundle refinement), in pixels."""
    poselib = _import_poselib()
    options = {"success_prob": confidence}
    if max_iters is not None:
        options["max_iterations"] = int(max_iters)
    try:
        if model == "homography":
            H, info = poselib.estimate_homography(p0, p1, {**options, "max_reproj_error": threshold_px}, {})
            inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
            return None if inliers.sum() < 4 else Fit(matrix=np.asarray(H, dtype=np.float64), inliers=inliers)
        cameras = _poselib_camera(K0), _poselib_camera(K1)
        pose, info = poselib.estimate_relative_pose(
            p0, p1, *cameras, {**options, "max_epipolar_error": threshold_px}, {}
        )
    except (RuntimeError, ValueError):
        return None
    inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
    R, t = np.asarray(pose.R), np.asarray(pose.t).reshape(3)
    if inliers.sum() < 5 or not (np.isfinite(R).all() and np.isfinite(t).all()) or np.linalg.norm(t) < 1e-12:
        return None
    t = t / np.linalg.norm(t)
    return Fit(matrix=skew(t) @ R, inliers=inliers, R=R, t=t)


def _poselib_camera(K: np.ndarray) -> dict:
    w, h = int(round(2 * K[0, 2])) + 1, int(round(2 * K[1, 2])) + 1
    return {"model": "PINHOLE", "width": w, "height": h, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}

