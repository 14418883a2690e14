"""Two-pass matching with a global prewarp: an inference strategy of the matcher layer (not in the paper).

A matcher trained on a bounded range of rotation and scale is not invariant to either. When two views
differ by a large rotation, zoom or tilt, the first pass still finds enough matches to estimate a
global transform ``T`` (image 0 -> image 1 pixels) with OpenCV RANSAC. One image is warped by it so
that the pair becomes nearly aligned, the pair is matched again, and the second pass's keypoints are
mapped back through ``T`` into the original images. The geometry of the output is therefore exact:
only what the network sees changes.

Decisions (fixed before any measurement, see docs/design.md "Prewarp"):

- The image whose warp *enlarges* it is the one warped (``|det J| >= 1`` at image 0's centre: image 0
  is warped into image 1's frame, otherwise image 1 into image 0's), so the warp never shrinks an
  image and needs no anti-aliasing; the other image stays as it is.
- The second pass runs only when the transform deforms the image by more than :data:`GATE_PX` (64 px):
  the mean displacement of image 0's corners after removing the translation at its centre.
  Translation alone changes nothing for a translation-equivariant matcher, and a small deformation is
  within what the single pass handles (validated, docs/design.md "gate by geometric verification").
- The first pass is kept when it has fewer than :data:`MIN_MATCHES` matches, the fit fails or is
  degenerate (a linear part outside :data:`MAX_SCALE`).
- Geometric verification decides the rest (issue 16; the rule was written down before it was tried,
  docs/design.md "Prewarp gate"). Both passes are verified by a fundamental-matrix RANSAC
  (:data:`VERIFY_THRESHOLD_PX`), which holds for any static scene, planar or not:

  1. *the transform must explain the scene*: among the first pass's F-inliers, the share that the
     fitted transform maps within :data:`FIT_THRESHOLD_PX` must reach :data:`MIN_EXPLAINED`. A scene
     with parallax that one global transform does not explain is not warped by it;
  2. *the second pass must verify better*: it is kept only when it has more F-inliers than the first.
     More matches alone prove nothing: a wrong warp returns many wrong ones.
- It works on one pair at a time at the pair's own image sizes (padding of a batch is cropped off),
  so batching never changes its decisions.

Coordinates follow docs/conventions.md (pixel centres at integers), which is what
``kornia.geometry.transform.warp_perspective`` assumes with ``align_corners=True``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from .. import ransac
from ..geometry import apply_homography, clamp_to_image, homography_transfer_error, image_corners, no_autocast
from . import PREWARP_MODES as MODES

#: Fewest first-pass matches from which a transform is fitted.
MIN_MATCHES = 30
#: RANSAC inlier threshold of the fit, pixels (half a coarse cell).
FIT_THRESHOLD_PX = 4.0
#: Second pass only when the transform moves image 0's corners by more than this, after removing
#: the translation at the centre (pixels; 8, one coarse cell, until the validation of issue 16 chose
#: 64: smaller warps cost real low-parallax pairs more accuracy than they gain).
GATE_PX = 64.0
#: A transform whose linear part scales by more than this (or its inverse) is treated as a failed fit.
MAX_SCALE = 8.0
#: Fundamental-matrix RANSAC threshold (pixels) of the verification of both passes.
VERIFY_THRESHOLD_PX = 1.0
#: Fewest share of the first pass's F-inliers that the transform must explain before it warps.
MIN_EXPLAINED = 0.5


def verified_inliers(keypoints0: np.ndarray, keypoints1: np.ndarray) -> np.ndarray:
    """``(K,)`` bool fundamental-matrix RANSAC inliers of ``(K, 2)`` matches (all False when no fit)."""
    fit = ransac.fit(
        keypoints0, keypoints1, "fundamental", VERIFY_THRESHOLD_PX, confidence=0.999, max_iters=2000
    )
    return np.zeros(len(keypoints0), dtype=bool) if fit is None else fit.inliers.astype(bool)


def explained_share(
    T: np.ndarray, keypoints0: np.ndarray, keypoints1: np.ndarray, inliers: np.ndarray
) -> float:
    """Share of the ``inliers`` (bool ``(K,)``) of ``(K, 2)`` matches that ``T`` maps within
    :data:`FIT_THRESHOLD_PX` (0 when there are none)."""
    if not inliers.any():
        return 0.0
    err = homography_transfer_error(T, keypoints0[inliers], keypoints1[inliers])
    return float(np.mean(err < FIT_THRESHOLD_PX))


def fit_transform(keypoints0: np.ndarray, keypoints1: np.ndarray, mode: str) -> np.ndarray | None:
    """``(3, 3)`` float64 transform with ``keypoints1 ~ T keypoints0`` fitted by RANSAC
    (:func:`affineformer.ransac.fit`, :data:`FIT_THRESHOLD_PX`), or None (fewer than
    :data:`MIN_MATCHES` matches, or no fit).

    Args:
        keypoints0, keypoints1: ``(K, 2)`` matched pixels. mode: "similarity" (rotation, uniform
            scale, translation), "affine" or "homography".
    """
    if mode not in MODES[1:]:
        raise ValueError(f"unknown prewarp mode {mode!r}; choose one of {', '.join(MODES[1:])}")
    if len(keypoints0) < MIN_MATCHES:
        return None
    fit = ransac.fit(keypoints0, keypoints1, mode, FIT_THRESHOLD_PX, confidence=0.999, max_iters=2000)
    return None if fit is None else fit.matrix


def jacobian(T: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``(2, 2)`` derivative of ``x -> T x`` (projective) at the pixel ``point`` ``(2,)``."""
    x, y = float(point[0]), float(point[1])
    u, v, w = T @ np.array([x, y, 1.0])
    return (T[:2, :2] * w - np.outer([u, v], T[2, :2])) / (w * w)


def deformation_px(T: np.ndarray, width: int, height: int) -> float:
    """Mean distance by which ``T`` moves the four corner pixels of a ``width`` x ``height`` image
    beyond the translation it applies at the image centre (0 for a pure translation)."""
    c = image_corners(width, height)
    centre = np.array([[(width - 1) / 2.0, (height - 1) / 2.0]])
    shift = apply_homography(T, centre)[0] - centre
    return float(np.mean(np.linalg.norm(apply_homography(T, c)[0] - c - shift, axis=1)))


def usable(T: np.ndarray | None, width: int, height: int, gate_px: float = GATE_PX) -> bool:
    """Whether ``T`` is a proper (orientation-keeping, finite, bounded-scale) map of image 0 whose
    deformation exceeds ``gate_px`` (:data:`GATE_PX`)."""
    if T is None:
        return False
    centre = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    if np.any(apply_homography(T, np.vstack([centre, image_corners(width, height)]))[1] <= 0):
        return False  # the line at infinity crosses the image
    J = jacobian(T, centre)
    s = np.linalg.svd(J, compute_uv=False)
    if np.linalg.det(J) <= 0 or s[0] > MAX_SCALE or s[1] < 1.0 / MAX_SCALE:
        return False
    return deformation_px(T, width, height) > gate_px


def warp(image: torch.Tensor, valid: torch.Tensor, T: np.ndarray, size: tuple[int, int]):
    """Warp ``image`` ``(1, 1, H, W)`` and its ``valid`` mask ``(1, H, W)`` by ``T`` (source pixels ->
    destination pixels) into a ``size`` = ``(h, w)`` frame: ``(1, 1, h, w)`` image (zero where invalid),
    ``(1, h, w)`` bool mask (True where every bilinear tap was a valid source pixel in front of the
    horizon)."""
    from kornia.geometry.transform import warp_perspective

    M = torch.as_tensor(T, dtype=torch.float32, device=image.device)[None]
    with no_autocast(image.device):  # the warp is geometry: fp32 also when the network runs in bf16
        out = warp_perspective(image.float(), M, size, mode="bilinear", align_corners=True)
        mask = warp_perspective(valid[:, None].float(), M, size, mode="bilinear", align_corners=True)[:, 0]
    # destination pixels whose source lies beyond the horizon (homogeneous w <= 0, where a projective
    # map folds over) or at infinity are invalid, whatever the resampling made of them
    h, w = size
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    back = np.linalg.inv(T)[2]
    ahead = (back[0] * xs + back[1] * ys + back[2] > 1e-9).to(image.device)
    keep = ahead[None] & torch.isfinite(mask) & (torch.nan_to_num(mask) > 0.999)
    out = torch.nan_to_num(out) * keep[:, None]
    return out.to(image.dtype), keep


Network = Callable[[dict], dict]


def rematch(
    network: Network,
    image0: torch.Tensor,
    image1: torch.Tensor,
    first: dict,
    mode: str,
    features: tuple | None = None,
    log: dict | None = None,
    min_explained: float = MIN_EXPLAINED,
    gate_px: float = GATE_PX,
) -> dict | None:
    """Second pass for one pair with prewarp ``mode``.

    Args:
        network: the single-pass matcher (:class:`~affineformer.model.AffineFormer`): a batch dict of
            ``image0``/``image1`` ``(1, 1, h, w)`` and ``mask0``/``mask1`` ``(1, h, w)`` in, a dict with
            ``keypoints0``, ``keypoints1``, ``confidence`` out.
        image0, image1: ``(1, 1, H, W)`` the pair at its own size (no batch padding).
        first: the first pass's ``keypoints0`` / ``keypoints1`` ``(K, 2)`` and ``confidence`` ``(K,)``.
        features: optional ``(features0, features1)``: the backbone outputs of ``image0`` / ``image1``
            from the first pass (None where unknown); the image that is not warped reuses its own, so
            the second pass runs the backbone on the warped image only.
        log: filled with the decision: ``decision`` (``"no-transform"``, ``"not-explained"``,
            ``"not-better"`` or ``"warped"``) and, where computed, ``explained``, ``verified_first``,
            ``verified_second``.
        min_explained, gate_px: the gate's :data:`MIN_EXPLAINED` and :data:`GATE_PX` (parameters for
            the validation that chose them).
    Returns:
        ``keypoints0``, ``keypoints1`` (in the pixels of ``image0`` / ``image1``) and ``confidence`` of
        the second pass, or None where the first pass is kept (see the module docstring).
    """
    if mode == "none":
        return None
    k0 = first["keypoints0"].double().cpu().numpy()
    k1 = first["keypoints1"].double().cpu().numpy()
    (h0, w0), (h1, w1) = image0.shape[-2:], image1.shape[-2:]
    log = {} if log is None else log
    T = fit_transform(k0, k1, mode)
    if not usable(T, w0, h0, gate_px):
        log["decision"] = "no-transform"
        return None
    first_inliers = verified_inliers(k0, k1)
    log["verified_first"] = int(first_inliers.sum())
    log["explained"] = explained_share(T, k0, k1, first_inliers)
    if log["explained"] < min_explained:
        log["decision"] = "not-explained"
        return None
    full0 = torch.ones(1, h0, w0, dtype=torch.bool, device=image0.device)
    full1 = torch.ones(1, h1, w1, dtype=torch.bool, device=image1.device)
    centre0 = np.array([(w0 - 1) / 2.0, (h0 - 1) / 2.0])
    given0, given1 = features if features is not None else (None, None)
    if abs(np.linalg.det(jacobian(T, centre0))) >= 1.0:  # image 0 is enlarged: warp it into frame 1
        warped, valid = warp(image0, full0, T, (h1, w1))
        sub = {"image0": warped, "image1": image1, "mask0": valid, "mask1": full1}
        if given1 is not None:
            sub["features1"] = given1
        back0, back1 = np.linalg.inv(T), None
    else:  # image 1 is enlarged by T^-1: warp it into frame 0
        warped, valid = warp(image1, full1, np.linalg.inv(T), (h0, w0))
        sub = {"image0": image0, "image1": warped, "mask0": full0, "mask1": valid}
        if given0 is not None:
            sub["features0"] = given0
        back0, back1 = None, T
    res = network(sub)
    dev, dt = first["keypoints0"].device, first["keypoints0"].dtype

    def back(kp: torch.Tensor, M: np.ndarray | None) -> torch.Tensor:
        if M is None:
            return kp.to(dt)
        return torch.from_numpy(apply_homography(M, kp.double().cpu().numpy())[0]).to(dev, dt)

    second = {
        "keypoints0": clamp_to_image(back(res["keypoints0"], back0), h0, w0),
        "keypoints1": clamp_to_image(back(res["keypoints1"], back1), h1, w1),
        "confidence": res["confidence"],
    }
    p0, p1 = (second[k].double().cpu().numpy() for k in ("keypoints0", "keypoints1"))
    n2 = int(verified_inliers(p0, p1).sum())
    log["verified_second"] = n2
    if n2 <= log["verified_first"]:
        log["decision"] = "not-better"
        return None
    log["decision"] = "warped"
    return second
