"""Metrics of the LoFTR-family evaluation protocols (``/shared/PROTOCOLS.md`` sections A and B).

Relative pose: essential matrix by RANSAC on K-normalised points (OpenCV, or PoseLib's LO-RANSAC),
pose error = max(rotation error, translation-direction error), AUC of the error-recall curve at
5/10/20 degrees; epipolar precision from the symmetric epipolar distance.
Homography: ``findHomography`` RANSAC, mean corner error, AUC at 1/3/5 and 3/5/10 pixels.

A pair whose estimation fails (fewer than 5 / 4 matches, no model found, degenerate input) gets an
infinite error: it counts as a miss at every threshold instead of raising.

Corner convention (homography): the four corners are the centres of the corner pixels,
``(0, 0), (W-1, 0), (W-1, H-1), (0, H-1)``, in the pixel convention of ``docs/conventions.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import UserError
from ..geometry import apply_homography, image_corners

POSE_THRESHOLDS = (5.0, 10.0, 20.0)
HOMOGRAPHY_THRESHOLDS = (1.0, 3.0, 5.0, 10.0)
ESTIMATORS = ("opencv", "poselib")


def error_auc(errors: Sequence[float] | np.ndarray, thresholds: Sequence[float]) -> dict[float, float]:
    """Area under the recall-vs-error curve up to each threshold, divided by the threshold.

    Errors are sorted, a point ``(0, 0)`` is prepended, recall steps by ``1/N`` per pair; the curve
    is cut at the threshold (holding the last recall) and integrated with the trapezoid rule.
    Infinite (failed) errors never count as recalled. Returns ``{threshold: auc in [0, 1]}``.
    """
    errs = np.sort(np.asarray(errors, dtype=np.float64).reshape(-1))
    if errs.size == 0:
        return {float(t): 0.0 for t in thresholds}
    if np.isnan(errs).any():
        raise ValueError("errors contain NaN; use inf for failed pairs")
    recall = np.arange(1, errs.size + 1, dtype=np.float64) / errs.size
    errs = np.concatenate([[0.0], errs])
    recall = np.concatenate([[0.0], recall])
    out = {}
    for t in thresholds:
        last = int(np.searchsorted(errs, t, side="right"))
        x = np.concatenate([errs[:last], [t]])
        y = np.concatenate([recall[:last], [recall[last - 1]]])
        out[float(t)] = float(np.trapezoid(y, x=x) / t)
    return out


# ----------------------------------------------------------------------------- relative pose


def angle_error_rotation(R: np.ndarray, R_gt: np.ndarray) -> float:
    """Rotation error ``arccos((tr(R^T R_gt) - 1) / 2)`` in degrees."""
    cos = (np.trace(np.asarray(R).T @ np.asarray(R_gt)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def angle_error_translation(t: np.ndarray, t_gt: np.ndarray) -> float:
    """Angle in degrees between translation directions, folded as ``min(e, 180 - e)``: the sign and
    scale of an essential-matrix translation are unobservable. ``inf`` when either is zero."""
    t, t_gt = np.asarray(t, dtype=np.float64).reshape(3), np.asarray(t_gt, dtype=np.float64).reshape(3)
    n = np.linalg.norm(t) * np.linalg.norm(t_gt)
    if n < 1e-12:
        return float("inf")
    e = float(np.degrees(np.arccos(np.clip(np.dot(t, t_gt) / n, -1.0, 1.0))))
    return min(e, 180.0 - e)


def relative_pose_error(
    T_0to1: np.ndarray, R: np.ndarray | None, t: np.ndarray | None
) -> tuple[float, float]:
    """(rotation error, translation angle error) in degrees of an estimate against ``T_0to1``
    ``(4, 4)``; ``(inf, inf)`` for a failed estimate (``R is None``)."""
    if R is None or t is None:
        return float("inf"), float("inf")
    T = np.asarray(T_0to1, dtype=np.float64)
    return angle_error_rotation(R, T[:3, :3]), angle_error_translation(t, T[:3, 3])


def pose_error(T_0to1: np.ndarray, R: np.ndarray | None, t: np.ndarray | None) -> float:
    """Pose error = max(rotation error, translation angle error), degrees; ``inf`` on failure."""
    return max(relative_pose_error(T_0to1, R, t))


def normalize_keypoints(kpts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels ``(N, 2)`` -> K-normalised image coordinates ``((x - cx) / fx, (y - cy) / fy)``
    (zero skew assumed, as in every benchmark here)."""
    K = np.asarray(K, dtype=np.float64)
    return (np.asarray(kpts, dtype=np.float64) - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]


@dataclass(frozen=True)
class PoseEstimate:
    """Result of a relative pose estimation: ``R`` (3, 3), unit ``t`` (3,), inlier mask (N,)."""

    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray


def _too_few(kpts0: np.ndarray, kpts1: np.ndarray, n: int) -> bool:
    """True when there are fewer than ``n`` distinct correspondences (or the arrays disagree)."""
    if len(kpts0) != len(kpts1) or len(kpts0) < n:
        return True
    return len(np.unique(np.concatenate([kpts0, kpts1], axis=1), axis=0)) < n


def estimate_pose_opencv(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    threshold_px: float = 0.5,
    confidence: float = 0.99999,
) -> PoseEstimate | None:
    """Essential matrix by OpenCV RANSAC on K-normalised points, then ``recoverPose``.

    The threshold in pixels is divided by the mean focal length (of both cameras, both axes).
    When OpenCV returns several stacked solutions, each is decomposed and the one with most
    cheirality inliers is kept. Returns None for fewer than 5 distinct matches or any OpenCV
    failure.
    """
    kpts0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    if _too_few(kpts0, kpts1, 5):
        return None
    K0, K1 = np.asarray(K0, dtype=np.float64), np.asarray(K1, dtype=np.float64)
    f_mean = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    n0, n1 = normalize_keypoints(kpts0, K0), normalize_keypoints(kpts1, K1)
    eye = np.eye(3)
    try:
        E, mask = cv2.findEssentialMat(
            n0, n1, eye, method=cv2.RANSAC, prob=confidence, threshold=threshold_px / f_mean
        )
    except cv2.error:
        return None
    if E is None or mask is None or E.size == 0 or E.shape[0] % 3 != 0 or not np.isfinite(E).all():
        return None
    best: PoseEstimate | None = None
    best_n = 0
    for E_i in np.split(E, E.shape[0] // 3):
        try:
            n, R, t, mask_i = cv2.recoverPose(E_i, n0, n1, eye, mask=mask.copy())
        except cv2.error:
            continue
        if n > best_n:
            best_n = int(n)
            best = PoseEstimate(R=R, t=t.reshape(3), inliers=mask.reshape(-1) > 0)
    return best


def poselib_available() -> bool:
    """True when the optional ``poselib`` package imports."""
    try:
        import poselib  # noqa: F401
    except ImportError:
        return False
    return True


def estimate_pose_poselib(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    threshold_px: float = 0.5,
    confidence: float = 0.99999,
) -> PoseEstimate | None:
    """Relative pose by PoseLib's LO-RANSAC (5-point solver, local optimisation, bundle refinement).

    ``threshold_px`` is the maximum epipolar error in pixels; PoseLib works in pixels through the
    pinhole cameras built from K0 and K1. None for fewer than 5 distinct matches or a failure.
    Raises :class:`UserError` when poselib is not installed.
    """
    try:
        import poselib
    except ImportError as exc:
        raise UserError("the poselib estimator needs PoseLib: pip install poselib") from exc
    kpts0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    if _too_few(kpts0, kpts1, 5):
        return None

    def camera(K: np.ndarray) -> dict:
        K = np.asarray(K, dtype=np.float64)
        w, h = int(round(2 * K[0, 2])) + 1, int(round(2 * K[1, 2])) + 1
        return {"model": "PINHOLE", "width": w, "height": h, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}

    try:
        pose, info = poselib.estimate_relative_pose(
            kpts0,
            kpts1,
            camera(K0),
            camera(K1),
            {"max_epipolar_error": threshold_px, "success_prob": confidence},
            {},
        )
    except (RuntimeError, ValueError):
        return None
    inliers = np.asarray(info.get("inliers", []), dtype=bool).reshape(-1)
    R, t = np.asarray(pose.R), np.asarray(pose.t).reshape(3)
    if inliers.sum() < 5 or not (np.isfinite(R).all() and np.isfinite(t).all()) or np.linalg.norm(t) < 1e-12:
        return None
    return PoseEstimate(R=R, t=t / np.linalg.norm(t), inliers=inliers)


def estimate_pose(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    estimator: str = "opencv",
    threshold_px: float = 0.5,
    confidence: float = 0.99999,
) -> PoseEstimate | None:
    """Dispatch to :func:`estimate_pose_opencv` or :func:`estimate_pose_poselib`."""
    if estimator == "opencv":
        return estimate_pose_opencv(kpts0, kpts1, K0, K1, threshold_px, confidence)
    if estimator == "poselib":
        return estimate_pose_poselib(kpts0, kpts1, K0, K1, threshold_px, confidence)
    raise UserError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]x`` of a 3-vector."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def symmetric_epipolar_distance(
    kpts0: np.ndarray, kpts1: np.ndarray, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray
) -> np.ndarray:
    """Squared symmetric epipolar distance ``(N,)`` in K-normalised coordinates under the true
    essential matrix ``E = [t]x R``:
    ``(x1^T E x0)^2 * (1 / ||(E x0)_{1,2}||^2 + 1 / ||(E^T x1)_{1,2}||^2)``."""
    T = np.asarray(T_0to1, dtype=np.float64)
    E = skew(T[:3, 3]) @ T[:3, :3]
    x0 = np.concatenate([normalize_keypoints(kpts0, K0), np.ones((len(kpts0), 1))], axis=1)
    x1 = np.concatenate([normalize_keypoints(kpts1, K1), np.ones((len(kpts1), 1))], axis=1)
    Ex0 = x0 @ E.T
    Etx1 = x1 @ E
    num = np.sum(x1 * Ex0, axis=1) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        d = num * (1.0 / (Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2) + 1.0 / (Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2))
    return np.nan_to_num(d, nan=np.inf)


def epipolar_precision(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    T_0to1: np.ndarray,
    threshold: float = 5e-4,
) -> float:
    """Fraction of matches whose :func:`symmetric_epipolar_distance` is below ``threshold``
    (0 with no matches)."""
    if len(kpts0) == 0:
        return 0.0
    return float(np.mean(symmetric_epipolar_distance(kpts0, kpts1, K0, K1, T_0to1) < threshold))


# ----------------------------------------------------------------------------- homography


def corner_error(H_est: np.ndarray | None, H_gt: np.ndarray, width: int, height: int) -> float:
    """Mean distance (pixels of image 1) between the four corners of image 0 (size ``width`` x
    ``height``) warped by the estimated and the true homography; ``inf`` if ``H_est`` is None."""
    if H_est is None:
        return float("inf")
    c = image_corners(width, height)
    d = np.linalg.norm(apply_homography(H_est, c)[0] - apply_homography(H_gt, c)[0], axis=1)
    err = float(np.mean(d))
    return err if np.isfinite(err) else float("inf")


def estimate_homography(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    estimator: str = "opencv",
    threshold_px: float = 3.0,
    confidence: float = 0.99999,
) -> np.ndarray | None:
    """Homography ``(3, 3)`` mapping image-0 pixels to image-1 pixels by OpenCV RANSAC
    (``findHomography``) or PoseLib LO-RANSAC; None for fewer than 4 distinct matches or a failure."""
    kpts0 = np.asarray(kpts0, dtype=np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, dtype=np.float64).reshape(-1, 2)
    if _too_few(kpts0, kpts1, 4):
        return None
    if estimator == "poselib":
        try:
            import poselib
        except ImportError as exc:
            raise UserError("the poselib estimator needs PoseLib: pip install poselib") from exc
        try:
            H, info = poselib.estimate_homography(
                kpts0, kpts1, {"max_reproj_error": threshold_px, "success_prob": confidence}, {}
            )
        except (RuntimeError, ValueError):
            return None
        if int(np.sum(info.get("inliers", []))) < 4:
            return None
    elif estimator == "opencv":
        try:
            H, _ = cv2.findHomography(
                kpts0, kpts1, method=cv2.RANSAC, ransacReprojThreshold=threshold_px, confidence=confidence
            )
        except cv2.error:
            return None
    else:
        raise UserError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    if (
        H is None
        or np.asarray(H).shape != (3, 3)
        or not np.isfinite(H).all()
        or abs(np.linalg.det(H)) < 1e-12
    ):
        return None
    return np.asarray(H, dtype=np.float64)
