"""The AffineFormer matcher itself, through the matcher layer (:class:`affineformer.Matcher`)."""

from __future__ import annotations

import numpy as np

from .base import MatchResult, as_result, check_gray


class AffineFormerMatcher:
    """AffineFormer (``variant`` "light" or "full"; ``weights`` "default", None for random
    initialisation, or a checkpoint path; ``prewarp`` a mode of :mod:`affineformer.inference.prewarp`,
    None for the weights' default; ``precision`` one of :data:`affineformer.runtime.PRECISIONS`;
    ``threshold``, ``min_confidence``, ``min_verified``, ``first_pass_scale``, ``rotation`` and
    ``scale`` as in :class:`affineformer.Matcher`) on one image pair at the given resolution (no
    resizing).

    Keypoints are in pixels of the given images.
    """

    name = "affineformer"

    def __init__(
        self,
        variant: str = "light",
        weights: str | None = "default",
        device: str | None = None,
        prewarp: str | None = None,
        precision: str = "auto",
        threshold: float | None = None,
        min_confidence: float | None = None,
        min_verified: int | None = None,
        first_pass_scale: float = 1.0,
        rotation: str = "none",
        scale: str = "none",
    ) -> None:
        from ..inference.matcher import Matcher

        self.matcher = Matcher(
            variant, weights=weights, device=device, max_size=0, prewarp=prewarp, precision=precision,
            threshold=threshold, min_confidence=min_confidence, min_verified=min_verified,
            first_pass_scale=first_pass_scale, rotation=rotation, scale=scale,
        )
        self.device = self.matcher.device
        self.variant, self.weights = variant, weights

    @property
    def model(self):
        """The network the matcher runs."""
        return self.matcher.model

    def match(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        res = self.matcher.match(check_gray(image0), check_gray(image1))
        return as_result(res.keypoints0, res.keypoints1, res.confidence)
