"""Classical baselines: OpenCV SIFT and ORB with nearest-neighbour matching."""

from __future__ import annotations

import cv2
import numpy as np

from .base import MatchResult, as_result, empty_result, mutual_nearest_neighbours, to_uint8


class SIFTMatcher:
    """OpenCV SIFT with Lowe's ratio test (default 0.8) or mutual nearest neighbours.

    Args:
        ratio: ratio-test threshold on the two nearest L2 distances (ignored when ``mutual``).
        mutual: match by mutual nearest neighbours instead of the ratio test.
        max_keypoints: keep the strongest keypoints (0: all that OpenCV finds).
    Scores: ``1 - d1 / d2`` (ratio test) or ``1 / (1 + d)`` (mutual NN).
    """

    def __init__(self, ratio: float = 0.8, mutual: bool = False, max_keypoints: int = 0) -> None:
        self.ratio, self.mutual = float(ratio), bool(mutual)
        self.name = "sift-mnn" if mutual else "sift"
        self._sift = cv2.SIFT_create(nfeatures=int(max_keypoints))

    def match(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        kp0, d0 = self._sift.detectAndCompute(to_uint8(image0), None)
        kp1, d1 = self._sift.detectAndCompute(to_uint8(image1), None)
        if d0 is None or d1 is None or len(kp0) < 2 or len(kp1) < 2:
            return empty_result()
        p0 = np.array([k.pt for k in kp0], dtype=np.float64)
        p1 = np.array([k.pt for k in kp1], dtype=np.float64)
        if self.mutual:
            i0, i1, dist = mutual_nearest_neighbours(d0, d1, "l2")
            return as_result(p0[i0], p1[i1], 1.0 / (1.0 + dist))
        knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d0, d1, k=2)
        i0, i1, score = [], [], []
        for pair in knn:
            if len(pair) == 2 and pair[0].distance < self.ratio * pair[1].distance:
                i0.append(pair[0].queryIdx)
                i1.append(pair[0].trainIdx)
                score.append(1.0 - pair[0].distance / max(pair[1].distance, 1e-12))
        i0, i1 = np.asarray(i0, dtype=np.int64), np.asarray(i1, dtype=np.int64)
        return as_result(p0[i0], p1[i1], np.asarray(score))


class ORBMatcher:
    """OpenCV ORB (``max_keypoints`` features, default 5000) with mutual nearest neighbours in
    Hamming distance; score ``1 - d / 256``."""

    name = "orb"

    def __init__(self, max_keypoints: int = 5000) -> None:
        self._orb = cv2.ORB_create(nfeatures=int(max_keypoints) if max_keypoints else 5000)

    def match(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        kp0, d0 = self._orb.detectAndCompute(to_uint8(image0), None)
        kp1, d1 = self._orb.detectAndCompute(to_uint8(image1), None)
        if d0 is None or d1 is None or len(kp0) == 0 or len(kp1) == 0:
            return empty_result()
        matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d0, d1)
        if not matches:
            return empty_result()
        p0 = np.array([kp0[m.queryIdx].pt for m in matches], dtype=np.float64)
        p1 = np.array([kp1[m.trainIdx].pt for m in matches], dtype=np.float64)
        return as_result(p0, p1, np.array([1.0 - m.distance / 256.0 for m in matches]))
