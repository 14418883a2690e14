"""Photometric augmentation of one grayscale view (applied to each view independently).

Geometry is never changed: the pixel at ``(x, y)`` stays at ``(x, y)``. Blur kernels are symmetric,
so they do not shift content either.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import UserError


@dataclass(frozen=True)
class PhotometricConfig:
    """Probabilities and ranges of each photometric change (applied in the order listed)."""

    p_brightness: float = 0.5
    brightness: float = 0.2  # additive shift in [-b, b]
    p_contrast: float = 0.5
    contrast: tuple[float, float] = (0.6, 1.4)  # factor around the image mean
    p_gamma: float = 0.3
    gamma: tuple[float, float] = (0.6, 1.6)
    p_blur: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)  # isotropic Gaussian, pixels
    p_motion_blur: float = 0.1
    motion_length: tuple[int, int] = (3, 9)  # odd kernel length, pixels
    p_noise: float = 0.4
    noise_std: tuple[float, float] = (0.005, 0.03)
    p_jpeg: float = 0.3
    jpeg_quality: tuple[int, int] = (30, 90)


def _gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    k = 2 * int(np.ceil(3 * sigma)) + 1
    return cv2.GaussianBlur(img, (k, k), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT_101)


def _motion_blur(img: np.ndarray, length: int, angle_deg: float) -> np.ndarray:
    length = length | 1  # odd, so the kernel is centred
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2, :] = 1.0
    c = (length - 1) / 2.0
    R = cv2.getRotationMatrix2D((c, c), angle_deg, 1.0)
    kernel = cv2.warpAffine(kernel, R, (length, length))
    kernel /= max(float(kernel.sum()), 1e-6)
    return cv2.filter2D(img, -1, kernel, borderType=cv2.BORDER_REFLECT_101)


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """Encode ``(H, W)`` float [0, 1] as JPEG at ``quality`` and decode it back."""
    u8 = np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        return img
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0


def photometric_augment(
    img: np.ndarray, rng: np.random.Generator, cfg: PhotometricConfig | None = None
) -> np.ndarray:
    """Randomly change brightness, contrast, gamma, blur, noise and JPEG artefacts of one view.

    Args:
        img: ``(H, W)`` float32 in [0, 1].
        rng: NumPy generator (all randomness comes from it).
        cfg: ranges and probabilities (default :class:`PhotometricConfig`).
    Returns:
        ``(H, W)`` float32 in [0, 1].
    """
    cfg = cfg or PhotometricConfig()
    out = np.asarray(img, dtype=np.float32).copy()
    if rng.random() < cfg.p_brightness:
        out += rng.uniform(-cfg.brightness, cfg.brightness)
    if rng.random() < cfg.p_contrast:
        m = float(out.mean())
        out = (out - m) * rng.uniform(*cfg.contrast) + m
    out = np.clip(out, 0.0, 1.0)
    if rng.random() < cfg.p_gamma:
        out = out ** rng.uniform(*cfg.gamma)
    if rng.random() < cfg.p_blur:
        out = _gaussian_blur(out, rng.uniform(*cfg.blur_sigma))
    if rng.random() < cfg.p_motion_blur:
        out = _motion_blur(
            out, int(rng.integers(cfg.motion_length[0], cfg.motion_length[1] + 1)), rng.uniform(0.0, 180.0)
        )
    if rng.random() < cfg.p_noise:
        out = out + rng.normal(0.0, rng.uniform(*cfg.noise_std), out.shape).astype(np.float32)
    out = np.clip(out, 0.0, 1.0)
    if rng.random() < cfg.p_jpeg:
        out = jpeg_roundtrip(out, int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)))
    return out.astype(np.float32)


def resolve_photometric(spec: bool | PhotometricConfig | dict | None) -> PhotometricConfig | None:
    """``True`` -> default config, ``False``/``None`` -> off, dict -> config with those fields."""
    if spec is None or spec is False:
        return None
    if spec is True:
        return PhotometricConfig()
    if isinstance(spec, dict):
        try:
            return PhotometricConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})
        except TypeError as exc:
            raise UserError(f"bad photometric augmentation option: {exc}") from exc
    if not isinstance(spec, PhotometricConfig):
        raise UserError(
            f"photometric must be a bool, a dict or a PhotometricConfig, not {type(spec).__name__}"
        )
    return spec
