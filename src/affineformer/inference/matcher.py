"""One-call matching: images in, NumPy matches in original-image pixels out.

Example::

    >>> from affineformer import Matcher
    >>> matcher = Matcher("light")
    >>> result = matcher.match("a.jpg", "b.jpg", geometry="homography")  # doctest: +SKIP
    >>> result.keypoints0.shape, result.inliers.sum(), result.matrix      # doctest: +SKIP

Images may be paths, NumPy arrays (gray / RGB / RGBA, uint8 / uint16 / float in [0, 1]) or torch
tensors (see :func:`affineformer.io.to_gray_float`). Keypoints follow docs/conventions.md (centre of
the top-left pixel at ``(0, 0)``) in the pixels of the *original* images, whatever ``max_size`` did.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import ransac
from ..errors import UserError
from ..io import LoadedImage, atomic_output, load_image, network_to_original
from ..options import check_option

logger = logging.getLogger(__name__)

#: Longest image side used when ``max_size`` is not given (photos above it are downscaled).
DEFAULT_MAX_SIZE = 1600
#: Side multiple the model pads to; pairs whose padded sizes agree share a batch.
PAD_MULTIPLE = 32
GEOMETRIES = ("homography", "fundamental", "essential")
#: ``Matcher(rotation=...)``: "none", or "search" (:mod:`affineformer.inference.rotation`).
ROTATION_MODES = ("none", "search")
#: ``Matcher(scale=...)``: "none", or "search" (:mod:`affineformer.inference.scale`).
SCALE_MODES = ("none", "search")
#: Default RANSAC thresholds in original-image pixels.
DEFAULT_RANSAC_THRESHOLD = {"homography": 3.0, "fundamental": 1.0, "essential": 1.0}
#: RANSAC confidence and iteration cap of :meth:`Matcher.match`'s ``geometry``.
RANSAC_CONFIDENCE, RANSAC_MAX_ITERS = 0.9999, 10000
#: Seed of the random initialisation when no trained weights are loaded (keeps runs repeatable).
INIT_SEED = 0


def network_max_size(max_size: int | None) -> int | None:
    """The longest side the network sees for a ``Matcher``'s ``max_size``: 0 -> None (no resizing),
    None -> :data:`DEFAULT_MAX_SIZE`."""
    return None if max_size == 0 else (max_size or DEFAULT_MAX_SIZE)


@dataclass
class MatchResult:
    """Matches of one image pair.

    Attributes:
        keypoints0, keypoints1: ``(K, 2)`` float32 ``(x, y)`` pixels of the original images.
        confidence: ``(K,)`` float32 coarse matching score in ``[0, 1]``.
        inliers: ``(K,)`` bool RANSAC inlier mask, or ``None`` without ``geometry``.
        geometry: "homography" | "fundamental" | "essential" | None.
        matrix: the fitted ``(3, 3)`` H (image 0 -> 1), F or E (``x1^T F x0 = 0``), or ``None``
            when not requested or not estimable (too few matches / degenerate).
        rotation, translation: relative pose ``X1 = R X0 + t`` (``|t| = 1``) for "essential".
        turn1: quarter turns (counter-clockwise) of image 1 that the rotation search chose (0 without
            the search); the keypoints are in image 1's own frame either way.
        image_size0, image_size1: ``(W, H)`` of the original images.
        scale0, scale1: original pixels per network pixel ``(sx, sy)``.
        network_size0, network_size1: ``(W, H)`` of the images the network saw.
        intermediates: when requested, one dict per cross block of NumPy arrays without the batch
            dimension (``flow0``, ``log_sigma0``, ``affine0``, ``fusion0`` and the ``1`` versions), in
            the network's 1/8-grid coordinates.
    """

    keypoints0: np.ndarray
    keypoints1: np.ndarray
    confidence: np.ndarray
    image_size0: tuple[int, int]
    image_size1: tuple[int, int]
    scale0: tuple[float, float] = (1.0, 1.0)
    scale1: tuple[float, float] = (1.0, 1.0)
    network_size0: tuple[int, int] | None = None
    network_size1: tuple[int, int] | None = None
    inliers: np.ndarray | None = None
    geometry: str | None = None
    matrix: np.ndarray | None = None
    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None
    intermediates: list[dict[str, np.ndarray]] | None = field(default=None, repr=False)
    turn1: int = 0

    def __len__(self) -> int:
        return int(len(self.keypoints0))

    @property
    def num_inliers(self) -> int | None:
        return None if self.inliers is None else int(self.inliers.sum())

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays saved by :meth:`save` (``inliers`` and ``matrix`` only when estimated)."""
        out = {"keypoints0": self.keypoints0, "keypoints1": self.keypoints1, "confidence": self.confidence}
        if self.inliers is not None:
            out["inliers"] = self.inliers
        if self.matrix is not None:
            out["matrix"] = self.matrix
        if self.rotation is not None and self.translation is not None:
            out["rotation"], out["translation"] = self.rotation, self.translation
        return out

    def save(self, path) -> None:
        """Write :meth:`arrays` to an ``.npz`` file atomically (the name is used exactly as given)."""
        with atomic_output(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **self.arrays())

    def summary(self) -> str:
        """One line: number of matches (and inliers)."""
        text = f"{len(self)} matches"
        if self.geometry is not None:
            fitted = "" if self.matrix is not None else ", not estimable"
            text += f", {self.num_inliers} {self.geometry} inliers{fitted}"
        return text


def estimate_geometry(
    keypoints0: np.ndarray,
    keypoints1: np.ndarray,
    geometry: str,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    ransac_threshold: float | None = None,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Fit H, F or E to one pair's matches as :meth:`Matcher.match` does (:func:`affineformer.ransac.fit`
    with :data:`DEFAULT_RANSAC_THRESHOLD`, :data:`RANSAC_CONFIDENCE`, :data:`RANSAC_MAX_ITERS`).

    Returns ``(matrix or None, inliers (K,) bool, R or None, t or None)``; R and t for "essential".
    """
    if geometry not in GEOMETRIES:
        raise UserError(f"unknown geometry {geometry!r}; choose one of {', '.join(GEOMETRIES)}")
    threshold_px = DEFAULT_RANSAC_THRESHOLD[geometry] if ransac_threshold is None else float(ransac_threshold)
    fit = ransac.fit(
        keypoints0, keypoints1, geometry, threshold_px, RANSAC_CONFIDENCE, RANSAC_MAX_ITERS, K0=K0, K1=K1
    )
    if fit is None:
        return None, np.zeros(len(keypoints0), dtype=bool), None, None
    return fit.matrix, fit.inliers, fit.R, fit.t


class Matcher:
    """Load the network once, then match image pairs.

    Args:
        variant: "light" or "full".
        weights: "default" (shipped weights), None (random init, seeded so runs repeat) or a path.
        device: "auto", "cpu", "cuda", "cuda:1", "mps", ...
        max_size: longest image side seen by the network; None uses :data:`DEFAULT_MAX_SIZE` and logs
            a one-line notice when it downsizes; 0 never resizes.
        threshold: coarse matching score threshold (None: the weights' validated default, see
            docs/weights.md; 0.2 without one).
        prewarp: two-pass matching mode of :mod:`affineformer.inference.prewarp` ("none",
            "similarity", "affine", "homography"; None: the weights' validated default, "none"
            without one).
        min_confidence: keep only matches whose returned confidence is at least this (0: all above
            the coarse ``threshold``). With a calibrated weights file the confidence is the expected
            share of correct matches (:mod:`affineformer.inference.calibration`), so 0.8 keeps matches
            of which about 80 % were correct on the validation pairs. None: the weights' validated
            floor (0 without one).
        min_verified: a pair whose matches hold fewer than this many inliers of a fundamental-matrix
            RANSAC (1 px, :func:`affineformer.inference.prewarp.verified_inliers`) gets no matches: the
            two images are taken not to overlap (checked on all matches, before ``min_confidence``).
            None: the weights' validated default (0, off, without one).
        precision: "auto" (bf16 on CPUs with AMX / AVX512-BF16 and on CUDA GPUs with bf16, fp32
            elsewhere), "fp32", "bf16" or "fp16": autocast of the network's features and matmul-heavy
            layers; geometry (keypoints, logits, sampling positions) stays fp32. The resolved value is
            :attr:`precision`.
        feature_cache: keep the backbone outputs of this many most recently matched images (0: off)
            and reuse them when the same :class:`LoadedImage` object comes again in a later pair, so an
            image matched with several others (``reconstruct``) runs the backbone once.
        rotation: "none", or "search": try image 1 turned by 0, 90, 180 and 270 degrees and match the
            turn whose quick pass verifies best (:mod:`affineformer.inference.rotation`).
        first_pass_scale: with a prewarp, run the first pass (whose job is the global transform) on
            the pair downscaled by this factor in (0, 1]; pairs that are not warped then get a
            full-resolution single pass (docs/design.md "A first pass at reduced resolution").
        scale: "none", or "search": also match the pair with image 0 or image 1 reduced to 1/2 and 0.3,
            and use the candidate that verifies best as the first pass (:mod:`affineformer.inference.scale`;
            for close/far pairs beyond the x2 zoom the network handles).
        backend: "torch", or "onnxruntime": the network runs as an exported ONNX graph in ONNX Runtime
            (fp32; :mod:`affineformer.inference.onnx_backend`), with the same resizing, prewarp, rotation
            search, calibration and output. ``onnx``: the exported file (``affineformer export onnx``);
            its metadata supplies the variant's config and the weights' inference defaults, so
            ``variant`` and ``weights`` are not used. Without ``onnx`` the chosen ``variant`` /
            ``weights`` are exported once to the cache folder.
    """

    def __init__(
        self,
        variant: str = "light",
        weights: str | None = "default",
        device: str = "auto",
        max_size: int | None = None,
        threshold: float | None = None,
        prewarp: str | None = None,
        precision: str = "auto",
        min_confidence: float | None = None,
        min_verified: int | None = None,
        first_pass_scale: float = 1.0,
        feature_cache: int = 0,
        rotation: str = "none",
        scale: str = "none",
        backend: str = "torch",
        onnx: str | os.PathLike | None = None,
    ) -> None:
        import torch

        from ..runtime import resolve_device, resolve_precision
        from ..weights import build_model, matcher_defaults, matcher_fields, resolve_weights

        if max_size is not None and max_size != 0 and max_size < 8:
            raise UserError(f"max_size must be 0 (no resizing) or at least 8 px, got {max_size}")
        # the options a weights file may also store: one range each (affineformer.options)
        for key, value, label in (
            ("prewarp", prewarp, "prewarp"),
            ("min_confidence", min_confidence, "min_confidence"),
            ("min_verified_matches", min_verified, "min_verified"),
        ):
            if value is not None:
                check_option(key, value, label)
        if not 0.0 < float(first_pass_scale) <= 1.0:
            raise UserError(f"first_pass_scale must lie in (0, 1], got {first_pass_scale}")
        from .onnx_backend import BACKENDS

        if backend not in BACKENDS:
            raise UserError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if onnx is not None and backend != "onnxruntime":
            raise UserError("an ONNX file is run with backend='onnxruntime' (--backend onnxruntime)")
        # the threshold's range is checked with the other network options (ModelConfig.replace)
        self.device = resolve_device(device)
        self.backend = backend
        self.max_size = max_size
        if backend == "onnxruntime":
            from .onnx_backend import OnnxNetwork, cached_export, require_onnx

            require_onnx("runtime")
            if self.device.type not in ("cpu", "cuda"):
                raise UserError(f"the ONNX Runtime backend runs on cpu or cuda, not {self.device.type}")
            if precision not in ("auto", "fp32"):
                raise UserError(f"the ONNX Runtime backend runs the fp32 graph, not {precision}")
            self.precision = "fp32"
            source = onnx if onnx is not None else cached_export(variant, weights)
            network = OnnxNetwork(source, device=self.device)
            if threshold is not None:
                network.with_threshold(threshold)
            self.model = network
            variant = network.variant
            defaults = matcher_fields(network.inference_defaults)
        else:
            self.precision = resolve_precision(precision, self.device)
            overrides = {} if threshold is None else {"match_threshold": float(threshold)}
            path = resolve_weights(variant, weights)  # warns once when "default" names no shipped file
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(INIT_SEED)
                model = build_model(variant=variant, weights=path, **overrides)
            # BatchNorm folded into the convolutions: the same function, fewer passes (inference only)
            self.model = model.eval().fold_batchnorm().to(self.device)
            defaults = matcher_defaults(path)
        #: the two-pass strategy: the caller's mode, else the weights' validated one, else "none"
        self.prewarp = prewarp or defaults.get("prewarp", "none")
        #: knots of the weights' confidence calibration (None: the network's score is returned as is)
        self.calibration = defaults.get("confidence_calibration")
        if min_confidence is None:
            min_confidence = defaults.get("min_confidence", 0.0)
        self.min_confidence = float(min_confidence)
        if min_verified is None:
            min_verified = defaults.get("min_verified_matches", 0)
        self.min_verified = int(min_verified)
        self.first_pass_scale = float(first_pass_scale)
        if rotation not in ROTATION_MODES:
            raise UserError(f"rotation must be one of {', '.join(ROTATION_MODES)}, got {rotation!r}")
        self.rotation = rotation
        if scale not in SCALE_MODES:
            raise UserError(f"scale must be one of {', '.join(SCALE_MODES)}, got {scale!r}")
        self.scale = scale
        if int(feature_cache) < 0:
            raise UserError(f"feature_cache must be at least 0, got {feature_cache}")
        self.feature_cache = int(feature_cache)
        #: id(LoadedImage) -> (the image, its backbone output); the image is held so its id stays unique
        self._features: dict[int, tuple[LoadedImage, tuple]] = {}
        self.variant = variant
        self.weights = weights
        self._resize_noticed = False

    @property
    def threshold(self) -> float:
        return float(self.model.config.match_threshold)

    def load(self, image: Any, name: str | None = None) -> LoadedImage:
        """Load and resize one image as :meth:`match` does."""
        loaded = load_image(image, network_max_size(self.max_size), name)
        if self.max_size is None and loaded.scale != (1.0, 1.0) and not self._resize_noticed:
            self._resize_noticed = True  # once per Matcher, not once per image
            w, h = loaded.original_size
            logger.warning(
                "note: %s is %dx%d, matching it at %dx%d (larger images are downscaled to max_size=%d)",
                loaded.name,
                w,
                h,
                *loaded.size,
                DEFAULT_MAX_SIZE,
            )
        return loaded

    def match(
        self,
        image0: Any,
        image1: Any,
        geometry: str | None = None,
        K0: np.ndarray | None = None,
        K1: np.ndarray | None = None,
        ransac_threshold: float | None = None,
        return_intermediates: bool = False,
    ) -> MatchResult:
        """Match one pair; see :class:`MatchResult`. ``K0``/``K1`` are in original-image pixels."""
        return self.match_batch(
            [(image0, image1)],
            geometry=geometry,
            K0=K0,
            K1=K1,
            ransac_threshold=ransac_threshold,
            return_intermediates=return_intermediates,
        )[0]

    __call__ = match

    def match_batch(
        self,
        pairs: Sequence[tuple[Any, Any]],
        batch_size: int = 4,
        geometry: str | None = None,
        K0: np.ndarray | None = None,
        K1: np.ndarray | None = None,
        ransac_threshold: float | None = None,
        return_intermediates: bool = False,
    ) -> list[MatchResult]:
        """Match many pairs, running up to ``batch_size`` pairs per forward pass.

        Pairs whose images pad to the same multiple of 32 are batched together: each image is
        zero-padded bottom-right to that size with a validity mask, exactly what the model does to a
        single image, so batching does not change which cells can match. Results come back in input
        order. ``K0``/``K1`` (one pair of intrinsics for all pairs) are used by "essential".
        """
        if geometry is not None and geometry not in GEOMETRIES:
            raise UserError(f"unknown geometry {geometry!r}; choose one of {', '.join(GEOMETRIES)}")
        if geometry == "essential":
            ransac.check_intrinsics(K0, "K0")
            ransac.check_intrinsics(K1, "K1")
        if batch_size < 1:
            raise UserError(f"batch_size must be at least 1, got {batch_size}")
        cache: dict[tuple[str, Any], LoadedImage] = {}

        def get(image: Any) -> LoadedImage:  # an image used in several pairs is loaded once
            is_path = isinstance(image, str | os.PathLike)
            key = ("path", os.fspath(image)) if is_path else ("object", id(image))
            if key not in cache:
                cache[key] = self.load(image)
            return cache[key]

        loaded = [(get(a), get(b)) for a, b in pairs]
        turns = [self._best_turn(a, b) if self.rotation == "search" else 0 for a, b in loaded]
        loaded = [(a, _turned(b, k)) for (a, b), k in zip(loaded, turns, strict=True)]
        same = (1.0, 1.0)
        scales = [self._best_scales(a, b) if self.scale == "search" else same for a, b in loaded]
        results: list[MatchResult | None] = [None] * len(loaded)

        def finish(k: int, res: MatchResult) -> None:
            if turns[k]:
                res = _unturned(res, turns[k])
            if geometry is not None:
                res.geometry = geometry
                res.matrix, res.inliers, res.rotation, res.translation = estimate_geometry(
                    res.keypoints0, res.keypoints1, geometry, K0, K1, ransac_threshold
                )
            results[k] = res

        groups: dict[tuple[int, ...], list[int]] = {}
        for k, (a, b) in enumerate(loaded):
            if scales[k] != same:  # a close/far pair: its first pass is the reduced one that won
                finish(k, self._match_small_first(a, b, scales[k], keep_first=True))
                continue
            groups.setdefault(_padded_key(a) + _padded_key(b), []).append(k)
        for indexes in groups.values():
            for start in range(0, len(indexes), batch_size):
                chunk = indexes[start : start + batch_size]
                for k, res in zip(
                    chunk, self._forward([loaded[k] for k in chunk], return_intermediates), strict=True
                ):
                    finish(k, res)
        return [r for r in results if r is not None]

    def _forward(
        self, chunk: list[tuple[LoadedImage, LoadedImage]], with_intermediates: bool
    ) -> list[MatchResult]:
        import torch

        from ..runtime import autocast
        from .prewarp import rematch

        prewarp = self.prewarp != "none"
        if prewarp and self.first_pass_scale < 1.0 and not with_intermediates:
            return [self._match_small_first(im0, im1) for im0, im1 in chunk]
        batch = _stack([pair[0].image for pair in chunk], [pair[1].image for pair in chunk], self.device)
        cached = self.feature_cache > 0 and len(chunk) == 1  # a batch of one: its features are its own
        if cached:
            for side in (0, 1):
                hit = self._features.get(id(chunk[0][side]))
                if hit is not None and hit[0] is chunk[0][side]:
                    batch[f"features{side}"] = hit[1]
        results = []
        with torch.inference_mode(), autocast(self.precision, self.device):
            out = self.model(
                batch, return_intermediates=with_intermediates, return_features=prewarp or cached
            )
            if cached:
                for side in (0, 1):
                    self._remember(chunk[0][side], _own_features(out, batch, side, 0, chunk[0][side]))
            for b, (im0, im1) in enumerate(chunk):
                sel = out["batch_indexes"] == b
                pair = {k: out[k][sel] for k in ("keypoints0", "keypoints1", "confidence")}
                log: dict = {}  # the prewarp's decision, with the F-inliers it counted on the way
                if prewarp:  # the second pass runs on the pair at its own size
                    (h0, w0), (h1, w1) = im0.image.shape, im1.image.shape
                    second = rematch(
                        self.model,
                        batch["image0"][b : b + 1, :, :h0, :w0],
                        batch["image1"][b : b + 1, :, :h1, :w1],
                        pair,
                        self.prewarp,
                        features=(_own_features(out, batch, 0, b, im0), _own_features(out, batch, 1, b, im1)),
                        log=log,
                    )
                    pair = second if second is not None else pair
                kept = "verified_second" if log.get("decision") == "warped" else "verified_first"
                pair = self._calibrated(self._verified(pair, log.get(kept)))
                results.append(self._result(pair, im0, im1, out, b, with_intermediates))
        return results

    def _best_turn(self, im0: LoadedImage, im1: LoadedImage) -> int:
        """The quarter turn of ``im1`` whose single pass at reduced resolution holds the most
        fundamental-matrix inliers (ties: the smaller turn)."""
        import torch

        from ..runtime import autocast
        from .rotation import SEARCH_SCALE, TURNS

        scale = min(SEARCH_SCALE, self.first_pass_scale)
        best, best_count = 0, -1
        a = _downscaled(im0.image, scale)
        with torch.inference_mode(), autocast(self.precision, self.device):
            for k in TURNS:
                turned = np.ascontiguousarray(np.rot90(im1.image, k))
                count = self._quick_inliers(a, _downscaled(turned, scale))
                if count > best_count:
                    best, best_count = k, count
        return best

    def _quick_inliers(self, image0: np.ndarray, image1: np.ndarray) -> int:
        """Fundamental-matrix inliers of one single pass on ``(H, W)`` images (0 below 8 matches): the
        score of the rotation and scale searches (call under inference mode and autocast)."""
        from .prewarp import verified_inliers

        out = self.model(_stack([image0], [image1], self.device))
        k0, k1 = (out[f"keypoints{i}"].double().cpu().numpy() for i in (0, 1))
        return int(verified_inliers(k0, k1).sum()) if len(k0) >= 8 else 0

    def _best_scales(self, im0: LoadedImage, im1: LoadedImage) -> tuple[float, float]:
        """The ``(scale0, scale1)`` of :func:`affineformer.inference.scale.candidates` whose single pass
        holds the most fundamental-matrix inliers (ties: the earlier candidate)."""
        import torch

        from ..runtime import autocast
        from .scale import candidates

        best, best_count = (1.0, 1.0), -1
        with torch.inference_mode(), autocast(self.precision, self.device):
            for s0, s1 in candidates():
                count = self._quick_inliers(_downscaled(im0.image, s0), _downscaled(im1.image, s1))
                if count > best_count:
                    best, best_count = (s0, s1), count
        return best

    def _remember(self, image: LoadedImage, features: tuple | None) -> None:
        """Keep ``image``'s backbone output, dropping the least recently stored beyond the cache size."""
        if features is None:
            return
        self._features.pop(id(image), None)
        self._features[id(image)] = (image, features)
        while len(self._features) > self.feature_cache:
            self._features.pop(next(iter(self._features)))

    def _match_small_first(
        self,
        im0: LoadedImage,
        im1: LoadedImage,
        factors: tuple[float, float] | None = None,
        keep_first: bool = False,
    ) -> MatchResult:
        """One pair with the first pass on the pair reduced by ``factors`` (default: both by
        :attr:`first_pass_scale`, docs/design.md "A first pass at reduced resolution"): the gate decides
        on the reduced pass's matches; a warped pair returns the second pass, any other the
        full-resolution single pass, or with ``keep_first`` (the scale search's winner) the reduced
        pass's matches in full-image pixels."""
        import torch

        from ..runtime import autocast
        from .prewarp import rematch

        if factors is None:
            factors = (self.first_pass_scale, self.first_pass_scale)
        pair_images = (im0.image, im1.image)
        small = [_downscaled(im, f) for im, f in zip(pair_images, factors, strict=True)]
        scales = [(big.shape[1] / s.shape[1], big.shape[0] / s.shape[0])
                  for big, s in zip(pair_images, small, strict=True)]
        full = _stack([im0.image], [im1.image], self.device)
        (h0, w0), (h1, w1) = im0.image.shape, im1.image.shape
        with torch.inference_mode(), autocast(self.precision, self.device):
            out = self.model(_stack([small[0]], [small[1]], self.device))
            first = {
                f"keypoints{k}": torch.from_numpy(
                    network_to_original(out[f"keypoints{k}"].float().cpu().numpy(), scales[k])
                ).to(out["confidence"].device)
                for k in (0, 1)
            }
            first["confidence"] = out["confidence"]
            log: dict = {}
            pair = rematch(
                self.model, full["image0"][:, :, :h0, :w0], full["image1"][:, :, :h1, :w1], first,
                self.prewarp, log=log,
            )
            kept = "verified_second"
            if pair is None and keep_first:  # the reduced pass is the answer
                pair, kept = first, "verified_first"
            elif pair is None:  # not warped: the output is the full-resolution single pass
                res = self.model(full)
                pair, kept = {k: res[k] for k in ("keypoints0", "keypoints1", "confidence")}, None
            pair = self._calibrated(self._verified(pair, log.get(kept) if kept else None))
        return self._result(pair, im0, im1, {}, 0, False)

    def _verified(self, pair: dict, num_verified: int | None = None) -> dict:
        """``pair``, or no matches when fewer than ``min_verified`` of them pass F-verification.
        ``num_verified``: their F-inlier count where the prewarp already counted it (None: count)."""
        if self.min_verified <= 0:
            return pair
        if num_verified is None:
            from .prewarp import verified_inliers

            k0, k1 = (pair[k].double().cpu().numpy() for k in ("keypoints0", "keypoints1"))
            num_verified = int(verified_inliers(k0, k1).sum())
        if num_verified >= self.min_verified:
            return pair
        return {k: pair[k][:0] for k in ("keypoints0", "keypoints1", "confidence")}

    def _calibrated(self, pair: dict) -> dict:
        """``pair`` with its confidence mapped by the weights' calibration and ``min_confidence`` applied."""
        if self.calibration is None and self.min_confidence <= 0.0:
            return pair
        import torch

        from .calibration import apply

        conf = pair["confidence"].float().cpu().numpy()
        if self.calibration is not None:
            conf = apply(self.calibration, conf)
        keep = torch.from_numpy(conf >= self.min_confidence).to(pair["keypoints0"].device)
        out = {k: pair[k][keep] for k in ("keypoints0", "keypoints1")}
        out["confidence"] = torch.from_numpy(conf.astype(np.float32)).to(pair["keypoints0"].device)[keep]
        return out

    @staticmethod
    def _result(
        pair: dict, im0: LoadedImage, im1: LoadedImage, out: dict, b: int, with_intermediates: bool
    ) -> MatchResult:
        """Pair ``b``'s matches (network pixels) as a :class:`MatchResult` in original-image pixels."""
        kp0 = pair["keypoints0"].float().cpu().numpy()
        kp1 = pair["keypoints1"].float().cpu().numpy()
        # the network clamps to the batch tensor; clamp to this image (as an unpadded run would)
        w1, h1 = im1.size
        k1 = np.stack([kp1[:, 0].clip(0, w1 - 1), kp1[:, 1].clip(0, h1 - 1)], axis=-1)
        inter = None
        if with_intermediates:
            blocks = out["intermediates"]
            inter = [{k: v[b].float().cpu().numpy() for k, v in block.items()} for block in blocks]
        return MatchResult(
            keypoints0=network_to_original(kp0, im0.scale),
            keypoints1=network_to_original(k1, im1.scale),
            confidence=pair["confidence"].float().cpu().numpy().astype(np.float32),
            image_size0=im0.original_size,
            image_size1=im1.original_size,
            scale0=im0.scale,
            scale1=im1.scale,
            network_size0=im0.size,
            network_size1=im1.size,
            intermediates=inter,
        )


def _own_features(out: dict, batch: dict, side: int, b: int, image: LoadedImage):
    """Pair ``b``'s backbone output for image ``side`` from the batched first pass, where it is that of
    the image alone: when the batch was not padded beyond the image's own padded size (beyond it, the
    batch's extra zeros differ from the network's own border padding within the receptive field)."""
    if _padded_key(image) != tuple(batch[f"image{side}"].shape[-2:]) or f"features{side}" not in out:
        return None  # (the ONNX Runtime backend returns no features)
    coarse, fine = out[f"features{side}"]
    return coarse[b : b + 1], fine[b : b + 1]


def _downscaled(image: np.ndarray, scale: float) -> np.ndarray:
    """``(H, W)`` ``image`` with its longest side scaled by ``scale`` (at least 8 px; OpenCV's area
    filter, :func:`affineformer.data.common.resize_image`); ``image`` itself at ``scale >= 1``."""
    from ..data.common import resize_image, resized_size

    if scale >= 1.0:
        return image
    h, w = image.shape
    return resize_image(image, resized_size(w, h, max(8, round(max(w, h) * scale)), 1))


def _turned(image: LoadedImage, k: int) -> LoadedImage:
    """``image`` turned by ``k`` quarter turns (``np.rot90``), as if the original had been."""
    if k % 4 == 0:
        return image
    swap = k % 2 == 1
    return LoadedImage(
        image=np.ascontiguousarray(np.rot90(image.image, k)),
        scale=image.scale[::-1] if swap else image.scale,
        original_size=image.original_size[::-1] if swap else image.original_size,
        name=image.name,
    )


def _unturned(res: MatchResult, k: int) -> MatchResult:
    """``res`` of a pair whose image 1 was turned by ``k`` quarter turns, in image 1's own frame."""
    from dataclasses import replace

    from .rotation import unrotated_points

    swap = k % 2 == 1
    w, h = res.image_size1[::-1] if swap else res.image_size1  # the unturned original's size
    kp1 = unrotated_points(res.keypoints1, k, w, h).astype(np.float32)
    return replace(
        res,
        keypoints1=kp1,
        image_size1=(w, h),
        scale1=res.scale1[::-1] if swap else res.scale1,
        network_size1=res.network_size1[::-1] if swap and res.network_size1 else res.network_size1,
        intermediates=None if k else res.intermediates,
        turn1=k,
    )


def _stack(images0: list[np.ndarray], images1: list[np.ndarray], device) -> dict:
    """The batch of ``image0`` / ``image1`` ``(B, 1, Hp, Wp)`` and ``mask0`` / ``mask1`` ``(B, Hp, Wp)``:
    ``(H, W)`` images zero-padded bottom-right to the largest side of their side, rounded up to
    :data:`PAD_MULTIPLE`, with True on their own pixels."""
    import torch

    batch = {}
    for side, images in ((0, images0), (1, images1)):
        hp = _round_up(max(im.shape[0] for im in images))
        wp = _round_up(max(im.shape[1] for im in images))
        tensor = np.zeros((len(images), 1, hp, wp), np.float32)
        mask = np.zeros((len(images), hp, wp), bool)
        for b, im in enumerate(images):
            tensor[b, 0, : im.shape[0], : im.shape[1]] = im
            mask[b, : im.shape[0], : im.shape[1]] = True
        batch[f"image{side}"] = torch.from_numpy(tensor).to(device)
        batch[f"mask{side}"] = torch.from_numpy(mask).to(device)
    return batch


def _round_up(n: int, multiple: int = PAD_MULTIPLE) -> int:
    return int(math.ceil(n / multiple) * multiple)


def _padded_key(image: LoadedImage) -> tuple[int, int]:
    h, w = image.image.shape
    return _round_up(h), _round_up(w)

