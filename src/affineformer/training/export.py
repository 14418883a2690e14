"""Export trained weights: Lightning checkpoint -> fp16 safetensors that ``build_model(weights=...)``
loads (the model config travels in the file's metadata)."""

from __future__ import annotations

import os
from pathlib import Path


def export_weights(checkpoint: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Write the model weights of a training ``checkpoint`` (``.ckpt``) as fp16 safetensors at ``path``.

    Returns the written path. The file records the model config, the source checkpoint and its
    global step.
    """
    import torch

    from ..errors import UserError
    from ..model import AffineFormer
    from ..model.config import config_from_dict
    from ..weights import read_state_dict, save_weights

    state, cfg = read_state_dict(checkpoint)
    if not cfg:
        raise UserError(f"{checkpoint} has no model config: is it an affineformer training checkpoint?")
    model = AffineFormer(config_from_dict(cfg))
    model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in state.items()})
    step = torch.load(checkpoint, map_location="cpu", weights_only=True).get("global_step", -1)
    return save_weights(model, path, {"source_checkpoint": Path(checkpoint).name, "global_step": step})
