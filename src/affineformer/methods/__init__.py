"""Matchers compared by the evaluation, behind one interface (:mod:`affineformer.methods.base`).

``build_method(name, **options)`` returns an object with ``name`` and
``match(image0, image1) -> (keypoints0 (K, 2), keypoints1 (K, 2), scores (K,))`` in pixels of the given
grayscale images. Names: see :data:`METHOD_NAMES`. Options (all optional): ``variant`` (default:
the ``weights`` file's own, else light),
``weights``, ``prewarp``, ``precision``, ``threshold`` and ``min_confidence``
(affineformer; ``affineformer-light`` and ``affineformer-full`` are the shipped files of those
variants whatever ``variant`` and ``weights`` say), ``loftr_weights`` (loftr, required),
``max_keypoints``, ``device``.
"""

from __future__ import annotations

from typing import Any

from ..errors import UserError
from .base import MatchResult, Method

METHOD_NAMES = (
    "affineformer",
    "affineformer-light",
    "affineformer-full",
    "sift",
    "sift-mnn",
    "orb",
    "xfeat",
    "disk+lightglue",
    "aliked+lightglue",
    "loftr",
)

#: The AffineFormer matcher options :func:`build_method` reads (besides ``variant``, ``weights`` and
#: ``device``), in :class:`~affineformer.methods.affineformer.AffineFormerMatcher`'s order.
AFFINEFORMER_OPTIONS = (
    "prewarp", "precision", "threshold", "min_confidence", "min_verified", "first_pass_scale", "rotation",
    "scale",
)

__all__ = ["AFFINEFORMER_OPTIONS", "METHOD_NAMES", "MatchResult", "Method", "build_method"]


def build_method(name: str, **options: Any) -> Method:
    """Build the matcher ``name`` (one of :data:`METHOD_NAMES`); UserError for unknown names or
    missing optional packages. Unknown options are ignored, so one option dict serves all."""
    key = name.strip().lower()
    device = options.get("device")
    max_kp = options.get("max_keypoints")
    if key == "sift":
        from .classical import SIFTMatcher

        return SIFTMatcher(ratio=options.get("ratio", 0.8), max_keypoints=max_kp or 0)
    if key == "sift-mnn":
        from .classical import SIFTMatcher

        return SIFTMatcher(mutual=True, max_keypoints=max_kp or 0)
    if key == "orb":
        from .classical import ORBMatcher

        return ORBMatcher(max_keypoints=max_kp or 5000)
    if key in ("affineformer", "affineformer-light", "affineformer-full"):
        from ..weights import choose_variant
        from .affineformer import AffineFormerMatcher

        # "affineformer-light" / "-full": that variant's shipped file with its own defaults, whatever
        # ``variant`` and ``weights`` say, so that both variants (or a candidate file beside them) run
        # in one evaluation; the other AffineFormer options apply to each
        shipped = key != "affineformer"
        weights = "default" if shipped else options.get("weights", "default")
        variant = key.split("-")[1] if shipped else choose_variant(options.get("variant"), weights)
        matcher = AffineFormerMatcher(
            variant,
            weights,
            device,
            options.get("prewarp"),
            options.get("precision", "auto"),
            options.get("threshold"),
            options.get("min_confidence"),
            options.get("min_verified"),
            options.get("first_pass_scale") or 1.0,
            options.get("rotation") or "none",
            options.get("scale") or "none",
        )
        matcher.name = key
        return matcher
    if key == "xfeat":
        from .learned import XFeatMatcher

        return XFeatMatcher(max_keypoints=max_kp or 4096, device=device)
    if key in ("disk+lightglue", "aliked+lightglue"):
        from .learned import MAX_KEYPOINTS, LightGlueMatcher

        return LightGlueMatcher(key.split("+")[0], max_keypoints=max_kp or MAX_KEYPOINTS, device=device)
    if key == "loftr":
        from .learned import KorniaLoFTRMatcher

        if not options.get("loftr_weights"):
            raise UserError("the loftr method needs a checkpoint: --loftr-weights PATH")
        return KorniaLoFTRMatcher(options["loftr_weights"], device=device)
    raise UserError(f"unknown method {name!r}; expected one of {', '.join(METHOD_NAMES)}")
