"""Image conversion for the photo cache: decode, BGR + validity mask, resize, encode, panoramas."""

from __future__ import annotations

import cv2
import numpy as np


def decode(data: bytes, name: str) -> np.ndarray:
    """Decode an image file's bytes as uint8 (16-bit images are scaled down), channels unchanged."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"cannot decode {name}")
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8) if img.dtype == np.uint16 else img.astype(np.uint8)
    return img


def to_bgr_and_mask(img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """BGR image plus a validity mask when the source had real transparency."""
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), None
    if img.shape[2] == 4:
        alpha = img[:, :, 3]
        bgr = img[:, :, :3].copy()
        if alpha.min() == 255:
            return bgr, None
        valid = alpha >= 128
        bgr[~valid] = (128, 128, 128)  # flat grey where the source is transparent (sky)
        return bgr, (valid.astype(np.uint8) * 255)
    return img[:, :, :3], None


def limit_side(img: np.ndarray, max_side: int, interp: int = cv2.INTER_AREA) -> np.ndarray:
    """Shrink `img` (keeping its aspect) so that its longest side is at most `max_side`."""
    h, w = img.shape[:2]
    s = max_side / max(h, w)
    if s >= 1:
        return img
    return cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=interp)


def encode_jpeg(img: np.ndarray, quality: int) -> bytes:
    """Optimised JPEG bytes of a BGR image."""
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality,
                                         cv2.IMWRITE_JPEG_OPTIMIZE, 1])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes (compression 9)."""
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def mean_gradient(bgr: np.ndarray) -> float:
    """Mean Sobel gradient magnitude of the grey image in [0, 1] units: a crude texture score."""
    g = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32) / 255.0
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return float(np.mean(np.sqrt(gx * gx + gy * gy)))


def stitch_tiles(tiles: list[np.ndarray]) -> np.ndarray:
    """Panorama tiles side by side, left to right, cut to the height of the lowest."""
    hmin = min(t.shape[0] for t in tiles)
    return np.hstack([t[:hmin] for t in tiles])


def panorama_pieces(strip: np.ndarray, max_side: int, overlap: int = 256) -> list[tuple[int, np.ndarray]]:
    """Cut a wide strip into pieces at most `max_side` wide overlapping by `overlap` px."""
    h, w = strip.shape[:2]
    if w <= max_side:
        return [(0, strip)]
    width = min(max_side, w)
    n = int(np.ceil((w - overlap) / (width - overlap)))
    starts = np.linspace(0, w - width, n).round().astype(int)
    return [(int(x), strip[:, x:x + width]) for x in starts]
