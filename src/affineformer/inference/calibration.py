"""Calibrated match confidence: a monotone map from the network's score to the share of correct matches.

The network's confidence is the dual-softmax probability of a coarse match (eq. 12, paper). Its
scale depends on the training and on the pair, so "0.2" means nothing to a user. A weights file may
carry a calibration (metadata ``inference.confidence_calibration``): knots ``(score, precision)`` of
an isotonic (non-decreasing) regression of "the match is correct" on the score, fitted on validation
pairs by ``scripts/calibrate_confidence.py``. The :class:`~affineformer.Matcher` then returns
``confidence = map(score)``: among matches of confidence about ``c``, a share of about ``c`` was
correct on those pairs, and ``min_confidence`` keeps only matches at or above a chosen precision.
A global map cannot make one pair's scores comparable with another's; it makes them mean on
average what they say, which the validation report measures (expected calibration error).
"""

from __future__ import annotations

import numpy as np

#: Most knots kept in a stored map (evenly spaced in rank along the fit).
MAX_KNOTS = 24


def isotonic_fit(scores: np.ndarray, correct: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pool-adjacent-violators fit of ``correct`` (bool ``(K,)``) on ``scores`` ``(K,)``.

    Returns knots ``(x, y)``, ``x`` increasing scores and ``y`` non-decreasing shares in [0, 1]:
    the mean score and mean correctness of each pooled block.
    """
    order = np.argsort(scores, kind="stable")
    x = np.asarray(scores, np.float64)[order]
    y = np.asarray(correct, np.float64)[order]
    # blocks: (sum of y, sum of x, count)
    sy, sx, n = [], [], []
    for xi, yi in zip(x, y, strict=True):
        sy.append(yi)
        sx.append(xi)
        n.append(1.0)
        while len(sy) > 1 and sy[-2] / n[-2] >= sy[-1] / n[-1]:
            a, b, c = sy.pop(), sx.pop(), n.pop()
            sy[-1] += a
            sx[-1] += b
            n[-1] += c
    counts = np.array(n)
    return np.array(sx) / counts, np.array(sy) / counts


def thin_knots(x: np.ndarray, y: np.ndarray, max_knots: int = MAX_KNOTS) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_knots`` of the knots, evenly by index, first and last kept (still monotone)."""
    if len(x) <= max_knots:
        return x, y
    idx = np.unique(np.round(np.linspace(0, len(x) - 1, max_knots)).astype(np.int64))
    return x[idx], y[idx]


def apply(knots: tuple[np.ndarray, np.ndarray] | list, scores: np.ndarray) -> np.ndarray:
    """Calibrated confidence of ``scores`` (any shape): linear between knots, constant beyond them."""
    x, y = (np.asarray(k, np.float64) for k in knots)
    return np.interp(np.asarray(scores, np.float64), x, y)


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> float:
    """Mean over equal-width confidence bins of ``|share correct - mean confidence|``, weighted by the
    bin's share of matches (0 for no matches)."""
    c = np.asarray(confidence, np.float64)
    ok = np.asarray(correct, np.float64)
    if c.size == 0:
        return 0.0
    b = np.minimum((c * bins).astype(np.int64), bins - 1)
    err = 0.0
    for k in range(bins):
        sel = b == k
        if sel.any():
            err += sel.mean() * abs(ok[sel].mean() - c[sel].mean())
    return float(err)
