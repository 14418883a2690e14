"""Training: config system, Lightning module, data mixing, schedule, driver and weight export.

Python use::

    from affineformer.training import load_config, train, export_weights
    cfg = load_config("configs/synthetic-light.yaml").replace("trainer", max_steps=40)
    last = train(cfg, "runs/synth")                # DIR/checkpoints/last.ckpt
    export_weights(last, "affineformer-light.safetensors")
"""

from .config import TrainConfig, load_config
from .export import export_weights
from .run import train

__all__ = ["TrainConfig", "export_weights", "load_config", "train"]
