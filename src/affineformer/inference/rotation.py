"""Rotation search (issue 20; an inference strategy of the matcher layer, not in the paper).

A transformer matcher on a coarse grid learns the rotations it was trained on (up to about 50
degrees here); a pair whose second image is turned by 90 or 180 degrees (a phone held the other way,
a camera on its side, aerial images) defeats its first pass, so neither the single pass nor the
prewarp gets a transform to work with. With ``rotation="search"`` the :class:`~affineformer.Matcher`
matches the first image against the second one turned by 0, 90, 180 and 270 degrees in a cheap
single pass at reduced resolution (:data:`SEARCH_SCALE`), keeps the turn whose matches hold the most
fundamental-matrix inliers (:func:`affineformer.inference.prewarp.verified_inliers`; ties go to the
smaller turn, so an upright pair stays upright), runs the usual pipeline (prewarp included) on the
turned pair, and maps the keypoints back into the second image's own frame, so the output geometry
is exact.

Turns are ``np.rot90``'s: ``k`` quarter turns counter-clockwise.
"""

from __future__ import annotations

import numpy as np

#: Scale of the search passes (the prewarp's ``first_pass_scale`` when it is smaller).
SEARCH_SCALE = 0.5
#: Quarter turns tried, in order of preference on ties.
TURNS = (0, 1, 2, 3)


def rotated_points(points: np.ndarray, k: int, width: int, height: int) -> np.ndarray:
    """Pixels ``(N, 2)`` of a ``width`` x ``height`` image -> the same points in ``np.rot90(image, k)``
    (pixel centres at integers, docs/conventions.md)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    k = int(k) % 4
    if k == 0:
        out = np.stack([x, y], 1)
    elif k == 1:
        out = np.stack([y, width - 1 - x], 1)
    elif k == 2:
        out = np.stack([width - 1 - x, height - 1 - y], 1)
    else:
        out = np.stack([height - 1 - y, x], 1)
    return out


def unrotated_points(points: np.ndarray, k: int, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`rotated_points`: pixels of ``np.rot90(image, k)`` -> pixels of the ``width``
    x ``height`` image."""
    k = int(k) % 4
    w_r, h_r = (height, width) if k % 2 else (width, height)
    return rotated_points(points, (4 - k) % 4, w_r, h_r)
