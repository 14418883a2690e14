"""Whether the network is being traced for export: the one switch between its eager fast paths and
the general path an exported graph needs."""

from __future__ import annotations

import torch


def exporting() -> bool:
    """True while the network is being traced for export (``torch.export`` / ONNX).

    The network then takes its general, shape-agnostic path where it would otherwise branch on data or
    shapes for speed (skip masking when every cell is valid, batch two images of equal size, return
    early on zero matches): the results are the same, and the exported graph stays valid for every
    input size and mask.
    """
    return bool(torch.compiler.is_exporting() or torch.jit.is_tracing() or torch.onnx.is_in_onnx_export())
