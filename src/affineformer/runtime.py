"""Where and how the package runs: the one device resolver and the one precision resolver of the
matcher layer, the evaluated methods, training and the benchmarks."""

from __future__ import annotations

import contextlib

from .errors import UserError

#: Inference precisions: "fp32", or autocast of the network's features and matmul-heavy layers to bf16 /
#: fp16 with geometry kept in fp32 (docs/design.md, "Mixed precision"); "auto" picks per device.
PRECISIONS = ("auto", "fp32", "bf16", "fp16")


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


def bf16_is_fast(device) -> bool:
    """Whether ``device`` has bf16 matmul units: a CPU with AMX tiles or AVX512-BF16 (Intel Sapphire
    Rapids and later, AMD Zen 4 and later), or a CUDA GPU with bf16 support."""
    import torch

    dev = torch.device(device)
    if dev.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if dev.type == "cpu":
        cpu = getattr(torch, "cpu", None)
        names = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
        probes = [getattr(cpu, name, None) for name in names]
        return any(bool(p()) for p in probes if p is not None)
    return False


def resolve_precision(precision: str, device) -> str:
    """``"auto"`` -> "bf16" where :func:`bf16_is_fast` (measured faster at the same accuracy there,
    README "Precision"), else "fp32"; the other values are checked and returned."""
    if precision not in PRECISIONS:
        raise UserError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if bf16_is_fast(device) else "fp32"
    return precision


def autocast(precision: str, device):
    """The context the network runs in for a resolved ``precision`` ("fp32": none)."""
    import torch

    if precision == "fp32":
        return contextlib.nullcontext()
    dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}[precision]
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)
