"""Ranges of the inference options, one table for every place that accepts them: a caller's options
(:class:`~affineformer.model.ModelConfig`, :class:`~affineformer.inference.Matcher`) and the inference
defaults stored in a weights file (:mod:`affineformer.weights`). Shared by the network and the matcher
layer, so it imports nothing of either (and no torch).
"""

from __future__ import annotations

import numbers
from collections.abc import Callable

from .errors import UserError

#: Prewarp modes of :mod:`affineformer.inference.prewarp`: the transform fitted to the first pass's
#: matches; "none" is the paper's single pass.
PREWARP_MODES = ("none", "similarity", "affine", "homography")


def _number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _integer(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def valid_calibration(knots) -> bool:
    """A stored confidence calibration (:mod:`affineformer.inference.calibration`): ``[x, y]``, at least
    two knots, ``x`` and ``y`` non-decreasing, ``y`` in [0, 1]."""
    if not (isinstance(knots, list | tuple) and len(knots) == 2):
        return False
    x, y = knots
    if not (isinstance(x, list | tuple) and isinstance(y, list | tuple) and len(x) == len(y) >= 2):
        return False
    if not all(_number(v) for v in (*x, *y)):
        return False
    rising = all(a <= b for a, b in zip(x[:-1], x[1:], strict=True)) and all(
        a <= b for a, b in zip(y[:-1], y[1:], strict=True)
    )
    return rising and 0.0 <= y[0] and y[-1] <= 1.0


#: Inference settings a weights file may carry as its validated defaults (metadata key "inference",
#: written by scripts/calibrate_inference.py), unless the caller overrides them. The network's own
#: (fields of :class:`~affineformer.model.ModelConfig`) are applied by
#: :func:`affineformer.weights.build_model`; the matcher layer's by :class:`affineformer.Matcher`.
NETWORK_INFERENCE_FIELDS = ("match_threshold", "fine_iterations")
MATCHER_INFERENCE_FIELDS = ("prewarp", "confidence_calibration", "min_verified_matches", "min_confidence")
INFERENCE_FIELDS = NETWORK_INFERENCE_FIELDS + MATCHER_INFERENCE_FIELDS

#: option name (one of :data:`INFERENCE_FIELDS`) -> (accepts the value, what the error message says it
#: must be).
RANGES: dict[str, tuple[Callable[[object], bool], str]] = {
    "match_threshold": (lambda v: _number(v) and 0.0 <= v < 1.0, "a number in [0, 1)"),
    "fine_iterations": (lambda v: _integer(v) and v >= 1, "an integer >= 1"),
    "prewarp": (lambda v: v in PREWARP_MODES, f"one of {', '.join(PREWARP_MODES)}"),
    "min_confidence": (lambda v: _number(v) and 0.0 <= v <= 1.0, "a number in [0, 1]"),
    "min_verified_matches": (lambda v: _integer(v) and v >= 0, "an integer >= 0"),
    "confidence_calibration": (
        valid_calibration,
        "two equal-length non-decreasing lists of knots (scores, shares in [0, 1])",
    ),
}


def check_option(key: str, value, label: str | None = None) -> None:
    """Raise :class:`UserError` ``"<label> must be <range>, got <value>"`` unless ``value`` lies in the
    range of option ``key`` (a key of :data:`RANGES`); ``label`` defaults to ``key`` (a caller's
    option spelled differently, e.g. the matcher's ``min_verified``, passes its own name)."""
    ok, expected = RANGES[key]
    if not ok(value):
        raise UserError(f"{label or key} must be {expected}, got {value!r:.60}")
