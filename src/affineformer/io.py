"""Image loading and safe file writing for the user API.

Every image reaches the network as a float32 grayscale array in ``[0, 1]`` of shape ``(H, W)``.
If an image is resized (longest side capped at ``max_size``), the scale is kept so that network
pixels map back to original pixels. Pixel-centre convention (docs/conventions.md): the centre of
pixel ``(0, 0)`` is ``(0, 0)``, so with ``s`` original pixels per network pixel

    original = (p + 0.5) * s - 0.5

Files are read with OpenCV as stored (EXIF orientation is *not* applied), which is also what COLMAP
sees, so keypoints stay valid for SfM.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UserError

#: The smallest image side the model accepts: one coarse (1/8) cell.
MIN_SIZE = 8

#: Luma weights (ITU-R BT.601) for R, G, B.
_LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


@dataclass(frozen=True)
class LoadedImage:
    """An image ready for the network.

    Attributes:
        image: ``(H, W)`` float32 grayscale in ``[0, 1]`` at network resolution.
        scale: ``(sx, sy)`` original pixels per network pixel (1.0 when not resized).
        original_size: ``(W, H)`` of the original image.
        name: file path or a short description of the source.
    """

    image: np.ndarray
    scale: tuple[float, float]
    original_size: tuple[int, int]
    name: str

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` at network resolution."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """Network pixels ``(..., 2)`` -> original pixels, ``(p + 0.5) * s - 0.5``."""
        return network_to_original(points, self.scale)

    def to_network(self, points: np.ndarray) -> np.ndarray:
        """Original pixels ``(..., 2)`` -> network pixels (inverse of :meth:`to_original`)."""
        s = np.asarray(self.scale, dtype=np.float64)
        return ((np.asarray(points, dtype=np.float64) + 0.5) / s - 0.5).astype(np.float32)


def network_to_original(points: np.ndarray, scale: tuple[float, float]) -> np.ndarray:
    """Network pixels ``(..., 2)`` -> original pixels with ``(sx, sy)`` original pixels per network pixel."""
    s = np.asarray(scale, dtype=np.float64)
    return ((np.asarray(points, dtype=np.float64) + 0.5) * s - 0.5).astype(np.float32)


def read_image_file(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file as stored (gray, BGR or BGRA; uint8, uint16 or float32).

    Raises:
        UserError: missing, unreadable, empty, corrupt or non-image file.
    """
    import cv2

    p = Path(path)
    if not p.exists():
        raise UserError(f"image not found: {p}")
    if p.is_dir():
        raise UserError(f"expected an image file, got a folder: {p}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read image {p}: {exc.strerror or exc}") from None
    if not data:
        raise UserError(f"image file is empty: {p}")
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None or array.size == 0:
        raise UserError(f"not a readable image (corrupt or unsupported format): {p}")
    if array.ndim == 3 and array.shape[2] >= 3:  # OpenCV gives BGR(A); keep RGB(A) from here on
        array = array[..., [2, 1, 0, *range(3, array.shape[2])]]
    return array


def to_gray_float(image: Any, name: str = "image") -> np.ndarray:
    """NumPy array or torch tensor -> ``(H, W)`` float32 grayscale in ``[0, 1]``.

    Accepted layouts: NumPy ``(H, W)``, ``(H, W, C)``; torch ``(H, W)``, ``(C, H, W)``, ``(1, C, H, W)``;
    ``C`` in {1, 3, 4} (colour is RGB, alpha is ignored). ``uint8`` is divided by 255, ``uint16`` by
    65535, floats must already lie in ``[0, 1]``.
    """
    array, channels_last = _as_numpy(image, name)
    if array.ndim == 3:
        if not channels_last:
            array = np.moveaxis(array, 0, -1)
        channels = array.shape[2]
        if channels not in (1, 3, 4):
            raise UserError(f"{name}: expected 1, 3 or 4 channels, got {channels}")
    elif array.ndim != 2:
        raise UserError(f"{name}: expected a 2-D gray or 3-D colour image, got shape {tuple(array.shape)}")

    if array.dtype == np.uint8:
        scaled = array.astype(np.float32) / 255.0
    elif array.dtype == np.uint16:
        scaled = array.astype(np.float32) / 65535.0
    elif array.dtype == np.bool_:
        scaled = array.astype(np.float32)
    elif np.issubdtype(array.dtype, np.floating):
        scaled = array.astype(np.float32)
        if not np.all(np.isfinite(scaled)):
            raise UserError(f"{name}: image contains NaN or infinite values")
        lo, hi = float(scaled.min()), float(scaled.max())
        if lo < -1e-3 or hi > 1 + 1e-3:
            raise UserError(f"{name}: float image values must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")
        scaled = np.clip(scaled, 0.0, 1.0)
    else:
        raise UserError(f"{name}: unsupported pixel type {array.dtype} (use uint8, uint16 or float)")

    if scaled.ndim == 3:
        scaled = scaled[..., 0] if scaled.shape[2] == 1 else scaled[..., :3] @ _LUMA
    return np.ascontiguousarray(scaled, dtype=np.float32)


def _as_numpy(image: Any, name: str) -> tuple[np.ndarray, bool]:
    """Return the array and whether a 3-D array is channels-last."""
    if isinstance(image, np.ndarray):
        return image, True
    try:  # torch is optional at this level; only convert if it looks like a tensor
        import torch
    except ImportError:  # pragma: no cover
        torch = None
    if torch is not None and isinstance(image, torch.Tensor):
        t = image.detach().cpu()
        while t.ndim == 4 and t.shape[0] == 1:
            t = t[0]
        if t.ndim == 4:
            raise UserError(f"{name}: expected a single image, got a batch of shape {tuple(image.shape)}")
        if t.dtype == torch.bfloat16 or t.dtype == torch.float16:
            t = t.float()
        return t.numpy(), False
    raise UserError(f"{name}: expected a file path, NumPy array or torch tensor, got {type(image).__name__}")


def resize_to_max(image: np.ndarray, max_size: int | None) -> tuple[np.ndarray, tuple[float, float]]:
    """Downscale so that the longest side is at most ``max_size`` (no upscaling).

    Returns the image and ``(sx, sy)`` original pixels per network pixel.
    """
    h, w = image.shape[:2]
    new_w, new_h = network_size(w, h, max_size)
    if (new_w, new_h) == (w, h):
        return image, (1.0, 1.0)
    import cv2

    resized = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
    return resized, (w / new_w, h / new_h)


def network_size(w: int, h: int, max_size: int | None) -> tuple[int, int]:
    """``(width, height)`` that :func:`resize_to_max` gives a ``w x h`` image (no upscaling)."""
    if max_size is None or max(h, w) <= max_size:
        return w, h
    factor = max_size / max(h, w)
    return max(1, round(w * factor)), max(1, round(h * factor))


def load_image(image: Any, max_size: int | None = None, name: str | None = None) -> LoadedImage:
    """Load a path / array / tensor, convert to gray ``[0, 1]`` and cap the longest side at ``max_size``.

    Raises:
        UserError: unreadable input or an image smaller than one coarse cell (8 px) on either side,
            before or after resizing.
    """
    if isinstance(image, LoadedImage):
        return image
    if isinstance(image, str | os.PathLike):
        name = name or str(image)
        gray = to_gray_float(read_image_file(image), name)
    else:
        name = name or f"<{type(image).__name__}>"
        gray = to_gray_float(image, name)
    h, w = gray.shape
    if min(h, w) < MIN_SIZE:
        raise UserError(f"{name}: image is {w}x{h} px, smaller than the minimum {MIN_SIZE} px per side")
    if max_size is not None and max_size < MIN_SIZE:
        raise UserError(f"max_size must be at least {MIN_SIZE} px, got {max_size}")
    resized, scale = resize_to_max(gray, max_size)
    rh, rw = resized.shape
    if min(rh, rw) < MIN_SIZE:
        raise UserError(
            f"{name}: resizing {w}x{h} to max_size={max_size} gives {rw}x{rh} px, smaller than {MIN_SIZE} px"
        )
    return LoadedImage(image=resized, scale=scale, original_size=(w, h), name=name)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target folder; move it onto ``path`` only on success.

    No partial file is ever left at ``path``: on any exception the temporary file is removed.

    Raises:
        UserError: the target folder does not exist or ``path`` is a folder.
    """
    target = Path(path)
    check_output_path(target)
    tmp = unique_temp_path(target)
    tmp.open("xb").close()  # created with the usual umask permissions, unlike mkstemp's 0600
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def unique_temp_path(target: Path) -> Path:
    """A fresh hidden name beside ``target`` (for files or folders that are renamed onto it)."""
    return target.parent / f".{target.name}.{uuid.uuid4().hex[:12]}.tmp"


def check_output_path(path: str | os.PathLike) -> Path:
    """Validate that ``path`` can be written (its folder exists and it is not a folder itself)."""
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise UserError(f"output path is a folder, expected a file name: {target}")
    if not parent.is_dir():
        raise UserError(f"output folder does not exist: {parent}")
    if not os.access(parent, os.W_OK):
        raise UserError(f"output folder is not writable: {parent}")
    return target
