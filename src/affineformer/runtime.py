"""Where the package runs: the one device resolver of the matcher layer, the evaluated methods and the
benchmarks."""

from __future__ import annotations

from .errors import UserError


def resolve_device(device: str | None = "auto"):
    """``"auto"`` (or None) -> CUDA if available, else Apple MPS, else CPU; otherwise the named
    ``torch.device``, checked to exist (UserError with a one-line reason otherwise)."""
    import torch

    if device is None or device == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        return torch.device("mps" if mps is not None and mps.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise UserError(f"unknown device {device!r} (use auto, cpu, cuda, cuda:N or mps)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"device {device!r} requested but CUDA is not available")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise UserError(f"device {device!r} does not exist ({torch.cuda.device_count()} CUDA device(s))")
    if dev.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise UserError(f"device {device!r} requested but Apple MPS is not available")
    return dev
