"""AffineFormer (paper Fig. 2): backbone -> position encoding -> interleaved self/cross blocks ->
dual-softmax + MNN coarse matches at 1/8 -> correlation refinement at 1/2.

This module is the network and nothing else: tensors in, tensors out, one pass (no NumPy, no
OpenCV). What is done around it at inference (resizing, the two-pass prewarp, the weights' validated
defaults) lives in :mod:`affineformer.inference`; ground truth and losses in :mod:`affineformer.training`.

Example::

    >>> import torch, affineformer
    >>> model = affineformer.build_model("light", weights=None)
    >>> out = model({"image0": torch.rand(1, 1, 240, 320), "image1": torch.rand(1, 1, 240, 320)})
    >>> sorted(out)
    ['batch_indexes', 'confidence', 'keypoints0', 'keypoints1']
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..geometry import clamp_to_image
from .backbone import build_backbone, fold_batchnorm
from .config import ModelConfig
from .matching import dual_softmax, dual_softmax_maxima, mutual_nearest_matches, similarity_matrix
from .position_encoding import position_encoding_map
from .refinement import FineRefiner, cell_centers_px
from .tracing import exporting
from .transformer import AttentionStack

#: Inputs are padded bottom-right to a multiple of this (1/32 tokens must tile the 1/8 grid).
DIVISOR = 32


def pad_image(
    image: torch.Tensor, mask: torch.Tensor | None, divisor: int = DIVISOR
) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-pad ``(B, 1, H, W)`` bottom-right to multiples of ``divisor``; returns it and the valid mask
    ``(B, Hp, Wp)`` bool (the input ``mask`` (B, H, W) AND not padding)."""
    b, _, h, w = image.shape
    hp, wp = -(-h // divisor) * divisor, -(-w // divisor) * divisor
    valid = (
        torch.ones(b, h, w, dtype=torch.bool, device=image.device) if mask is None else mask.to(torch.bool)
    )
    if (hp, wp) != (h, w):
        image = F.pad(image, (0, wp - w, 0, hp - h))
        valid = F.pad(valid, (0, wp - w, 0, hp - h), value=False)
    return image, valid


def coarse_mask(valid: torch.Tensor, stride: int = 8) -> torch.Tensor:
    """``(B, Hp, Wp)`` pixel mask -> ``(B, Hp/stride, Wp/stride)``: a cell is valid when the pixel at its
    centre is (centre ``stride*c + (stride-1)/2`` lies in pixel ``stride*c + stride/2``)."""
    return valid[:, stride // 2 :: stride, stride // 2 :: stride]


def _check_image(name: str, image: torch.Tensor) -> None:
    if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 1:
        raise ValueError(f"{name} must be a (B, 1, H, W) tensor, got {getattr(image, 'shape', type(image))}")
    if image.shape[-1] < 8 or image.shape[-2] < 8:
        raise ValueError(f"{name} is {tuple(image.shape[-2:])}: smaller than one 8x8 coarse cell")


class AffineFormer(nn.Module):
    """The matcher. See :meth:`forward` for inputs and outputs, ``docs/conventions.md`` for coordinates."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        self.backbone = build_backbone(config.backbone, config.d_model, config.fine_dim)
        self.attention = AttentionStack(config)
        self.refiner = FineRefiner(config.fine_dim, config.fine_window, config.fine_hidden)
        # channels-last layout for every 4-D weight and the 1/8 maps: same numbers, 1.3-1.7x faster
        # convolutions, pooling and resampling on CPU (oneDNN) and GPU (cuDNN)
        self.to(memory_format=torch.channels_last)

    def fold_batchnorm(self) -> AffineFormer:
        """Fold the backbone's BatchNorm into its convolutions for inference (in place; eval mode).

        The same function, about 8 % faster on CPU; afterwards the network cannot be trained or load
        weights (do both before). :class:`affineformer.Matcher` does this after loading the weights.
        """
        self.eval()
        fold_batchnorm(self.backbone)
        return self

    @property
    def fine_radius_px(self) -> float:
        """``R``: refined point = target cell centre + offset * R (pixels)."""
        return self.refiner.radius_px

    def _features(self, img0: torch.Tensor, img1: torch.Tensor, given0=None, given1=None):
        """Backbone outputs of both padded images, batched when their shapes agree; ``given*``: the
        ``(coarse, fine)`` of an image computed before (``forward(..., return_features=True)``)."""
        for name, img, given in (("features0", img0, given0), ("features1", img1, given1)):
            if given is not None and tuple(given[0].shape[-2:]) != (img.shape[-2] // 8, img.shape[-1] // 8):
                raise ValueError(f"{name} were computed for another image size than {tuple(img.shape[-2:])}")
        if given0 is None and given1 is None and not exporting() and img0.shape == img1.shape:
            c, f = self.backbone(torch.cat([img0, img1]))
            b = img0.shape[0]
            return c[:b], c[b:], f[:b], f[b:]
        c0, f0 = self.backbone(img0) if given0 is None else given0
        c1, f1 = self.backbone(img1) if given1 is None else given1
        return c0, c1, f0, f1

    def extract(self, batch: dict, keep_sim: bool = True, dense: bool = True) -> dict:
        """Dense outputs used for supervision (keys in docs/conventions.md).

        Args: ``batch`` with ``image0``/``image1`` (B, 1, H, W) in [0, 1], optional ``mask0``/``mask1``
        (B, H, W) bool (True = real pixel), optional ``features0``/``features1``: an image's backbone
        ``(coarse, fine)`` from an earlier pass (the ``features`` output of :meth:`forward`), used instead of
        running the backbone on it again. ``keep_sim=False`` (inference without autograd) drops
        ``sim_matrix`` and computes the assignment in its buffer, saving two N x M buffers.
        ``dense=False`` (inference without autograd, what :meth:`forward` uses) returns no
        ``conf_matrix`` but its ``assignment_maxima`` (row maxima, their columns, column maxima: all
        that the mutual-nearest matching reads), computed without materialising the assignment.
        """
        _check_image("image0", batch["image0"])
        _check_image("image1", batch["image1"])
        img0, valid0 = pad_image(batch["image0"], batch.get("mask0"))
        img1, valid1 = pad_image(batch["image1"], batch.get("mask1"))
        c0, c1, f0, f1 = self._features(img0, img1, batch.get("features0"), batch.get("features1"))
        backbone = {"features0": (c0, f0), "features1": (c1, f1)}
        hw0_c, hw1_c = tuple(c0.shape[-2:]), tuple(c1.shape[-2:])
        m0, m1 = coarse_mask(valid0), coarse_mask(valid1)
        cl = torch.channels_last
        c0 = (c0 + position_encoding_map(*hw0_c, self.config.d_model, c0.device).to(c0.dtype)).contiguous(
            memory_format=cl
        )
        c1 = (c1 + position_encoding_map(*hw1_c, self.config.d_model, c1.device).to(c1.dtype)).contiguous(
            memory_format=cl
        )
        c0, c1, infos = self.attention(c0, c1, m0, m1)
        feat_c0, feat_c1 = c0.flatten(2).transpose(1, 2), c1.flatten(2).transpose(1, 2)
        mask0_c, mask1_c = m0.flatten(1), m1.flatten(1)
        sim = similarity_matrix(feat_c0, feat_c1, self.config.temperature, mask0_c, mask1_c)
        # in place and chunked in eager inference; an exported graph takes the plain formulas (no loop)
        inplace = not keep_sim and not torch.is_grad_enabled() and not exporting()
        maxima = None
        if not dense and inplace:
            conf, maxima = None, dual_softmax_maxima(sim)
        else:
            conf = dual_softmax(sim, mask0_c, mask1_c, inplace=inplace)
        return {
            "feat_c0": feat_c0,
            "feat_c1": feat_c1,
            "feat_f0": f0,
            "feat_f1": f1,
            "hw0_c": hw0_c,
            "hw1_c": hw1_c,
            "hw0_f": tuple(f0.shape[-2:]),
            "hw1_f": tuple(f1.shape[-2:]),
            "mask0_c": mask0_c,
            "mask1_c": mask1_c,
            "sim_matrix": None if inplace else sim,
            "conf_matrix": conf,
            "assignment_maxima": maxima,
            "flows": infos,
            "image_hw0": tuple(batch["image0"].shape[-2:]),
            "image_hw1": tuple(batch["image1"].shape[-2:]),
            **backbone,
        }

    def coarse_matches(self, feats: dict, threshold: float | torch.Tensor | None = None) -> dict:
        """Dual-softmax + mutual-nearest-neighbour matches of :meth:`extract`'s ``conf_matrix`` with the
        config's threshold (or ``threshold``: a float, or a 0-d tensor in an exported graph), border
        removal and cap: ``b_ids``, ``i_ids``, ``j_ids``, ``scores`` (K,)."""
        cfg = self.config
        return mutual_nearest_matches(
            feats["conf_matrix"] if feats.get("conf_matrix") is not None else feats["assignment_maxima"],
            cfg.match_threshold if threshold is None else threshold,
            feats["hw0_c"],
            feats["hw1_c"],
            feats["mask0_c"],
            feats["mask1_c"],
            cfg.border_rm,
            cfg.max_matches,
        )

    def refine(
        self,
        feats: dict,
        b_ids: torch.Tensor,
        i_ids: torch.Tensor,
        j_ids: torch.Tensor,
        keypoints0: torch.Tensor | None = None,
    ) -> dict:
        """Refine coarse matches ``(b, i, j)``: keypoints0 / center1 / offset / keypoints1 (K, 2).

        ``offset`` is ``(keypoints1 - center1) / R`` (R: the refiner's window radius in pixels). With
        ``config.fine_iterations`` = n > 1 the refiner runs n times, each time on the target window
        centred on the previous estimate (the first pass is the paper's refinement).
        ``keypoints0`` ``(K, 2)``: source points inside cells ``i`` to refine instead of the cell
        centres (training on sparse tracks queries the refiner where the ground truth is known).
        """
        center0 = cell_centers_px(i_ids, feats["hw0_c"][1]) if keypoints0 is None else keypoints0.float()
        center1 = cell_centers_px(j_ids, feats["hw1_c"][1])
        radius = self.fine_radius_px
        source = self.refiner.source(feats["feat_f0"], b_ids, center0)  # the same for every pass
        keypoints1 = center1
        for _ in range(self.config.fine_iterations):
            step = self.refiner.offset(source, feats["feat_f1"], b_ids, keypoints1)
            keypoints1 = keypoints1 + radius * step
        return {
            "keypoints0": center0,
            "center1": center1,
            "offset": (keypoints1 - center1) / radius,
            "keypoints1": keypoints1,
        }

    def forward(self, batch: dict, return_intermediates: bool = False, return_features: bool = False) -> dict:
        """Match the image pairs of ``batch``: the paper's single pass.

        Args:
            batch: ``image0``, ``image1`` ``(B, 1, H, W)`` float in [0, 1] (any H, W >= 8; the two images
                may differ in size); optional ``mask0``, ``mask1`` ``(B, H, W)`` bool; optional
                ``features0``/``features1``: that image's backbone output from an earlier pass (the
                ``features*`` this method returns with ``return_features``), not computed again.
            return_intermediates: also return ``intermediates``: per cross block a dict with ``flow0``
                (B, H/32', W/32', 2) in image-1 1/8-grid coordinates, ``log_sigma0``, ``affine0``
                (B, H8/4, W8/4, 2, 3), ``fusion0`` (B, H8, W8), and the same with suffix 1 (1 -> 0).
            return_features: also return ``features0``, ``features1``: each image's backbone output
                ``(coarse (B, C, Hp/8, Wp/8), fine (B, Cf, Hp/2, Wp/2))`` at its padded size ``Hp, Wp``.
        Returns:
            a new dict: ``keypoints0``, ``keypoints1`` (K, 2) float pixels (x, y) of the input images,
            ``confidence`` (K,), ``batch_indexes`` (K,) long.
        """
        feats = self.extract(batch, keep_sim=False, dense=False)  # dense anyway under autograd
        out = self.match_features(feats)
        if return_intermediates:
            out["intermediates"] = feats["flows"]
        if return_features:
            out["features0"], out["features1"] = feats["features0"], feats["features1"]
        return out

    def match_features(self, feats: dict, threshold: float | torch.Tensor | None = None) -> dict:
        """Coarse matches and their refinement from :meth:`extract`'s output, with the current config's
        threshold (or ``threshold``) and refinement passes; the keys of :meth:`forward` without
        ``intermediates``."""
        mt = self.coarse_matches(feats, threshold)
        ref = self.refine(feats, mt["b_ids"], mt["i_ids"], mt["j_ids"])
        return {
            "keypoints0": ref["keypoints0"],
            "keypoints1": clamp_to_image(ref["keypoints1"], *feats["image_hw1"]),
            "confidence": mt["scores"],
            "batch_indexes": mt["b_ids"],
        }

