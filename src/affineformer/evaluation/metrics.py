"""Metrics of the LoFTR-family evaluation protocols (``/shared/PROTOCOLS.md`` sections A and B).

Relative pose: pose error = max(rotation error, translation-direction error) of the essential matrix
that :func:`affineformer.ransac.fit` estimates, AUC of the error-recall curve at 5/10/20 degrees;
epipolar precision from the symmetric epipolar distance.
Homography: mean corner error of the fitted homography, AUC at 1/3/5 and 3/5/10 pixels.

A pair whose estimation fails (``fit`` returns None: too few distinct matches, no model found,
degenerate input) gets an infinite error: it counts as a miss at every threshold instead of raising.

Corner convention (homography): the four corners are the centres of the corner pixels,
``(0, 0), (W-1, 0), (W-1, H-1), (0, H-1)``, in the pixel convention of ``docs/conventions.md``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..geometry import apply_homography, image_corners, normalize_keypoints, skew

POSE_THRESHOLDS = (5.0, 10.0, 20.0)
HOMOGRAPHY_THRESHOLDS = (1.0, 3.0, 5.0, 10.0)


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


def symmetric_epipolar_distance(
    keypoints0: np.ndarray, keypoints1: np.ndarray, K0: np.ndarray, K1: np.ndarray, T_0to1: np.ndarray
) -> np.ndarray:
    """Squared symmetric epipolar distance ``(N,)`` in K-normalised coordinates under the true
    essential matrix ``E = [t]x R``:
    ``(x1^T E x0)^2 * (1 / ||(E x0)_{1,2}||^2 + 1 / ||(E^T x1)_{1,2}||^2)``."""
    T = np.asarray(T_0to1, dtype=np.float64)
    E = skew(T[:3, 3]) @ T[:3, :3]
    x0 = np.concatenate([normalize_keypoints(keypoints0, K0), np.ones((len(keypoints0), 1))], axis=1)
    x1 = np.concatenate([normalize_keypoints(keypoints1, K1), np.ones((len(keypoints1), 1))], axis=1)
    Ex0 = x0 @ E.T
    Etx1 = x1 @ E
    num = np.sum(x1 * Ex0, axis=1) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        d = num * (1.0 / (Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2) + 1.0 / (Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2))
    return np.nan_to_num(d, nan=np.inf)


def epipolar_precision(
    keypoints0: np.ndarray,
    keypoints1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    T_0to1: np.ndarray,
    threshold: float = 5e-4,
) -> float:
    """Fraction of matches whose :func:`symmetric_epipolar_distance` is below ``threshold``
    (0 with no matches)."""
    if len(keypoints0) == 0:
        return 0.0
    return float(np.mean(symmetric_epipolar_distance(keypoints0, keypoints1, K0, K1, T_0to1) < threshold))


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
