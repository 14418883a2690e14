"""The AffineFormer matcher itself, through :func:`affineformer.model.build_model`."""

from __future__ import annotations

import numpy as np

from ..errors import UserError
from .base import MatchResult, as_result, to_tensor


class AffineFormerMatcher:
    """AffineFormer (``variant`` "light" or "full"; ``weights`` "default", None for random
    initialisation, or a checkpoint path; ``prewarp`` a mode of :mod:`affineformer.prewarp`, None for
    the weights' default) on one image pair at the given resolution.

    The model pads each image bottom-right to a multiple of 32 itself; its keypoints are in pixels
    of the given images.
    """

    name = "affineformer"

    def __init__(
        self,
        variant: str = "light",
        weights: str | None = "default",
        device: str | None = None,
        prewarp: str | None = None,
    ) -> None:
        import torch

        try:
            from ..model import build_model
        except ImportError as exc:
            raise UserError(f"the AffineFormer model cannot be imported: {exc}") from exc
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        overrides = {} if prewarp is None else {"prewarp": prewarp}
        self.model = build_model(variant, weights=weights, **overrides).eval().to(self.device)
        self.variant, self.weights = variant, weights

    def match(self, image0: np.ndarray, image1: np.ndarray) -> MatchResult:
        import torch

        with torch.inference_mode():
            t0, t1 = to_tensor(image0, self.device), to_tensor(image1, self.device)
            out = self.model({"image0": t0, "image1": t1})
        return as_result(out["keypoints0"], out["keypoints1"], out["confidence"])
