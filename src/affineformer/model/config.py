"""Network configuration: one dataclass, the paper's two variants as named presets, and the ablation
switches of Tab. 3 (ablation) and the supplement's regularization table.

Use :func:`model_config` to get a preset with overrides::

    cfg = model_config("light", use_affine=False)   # "rectangular patches" ablation row
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import UserError
from ..options import NETWORK_INFERENCE_FIELDS, check_option


@dataclass(frozen=True)
class ModelConfig:
    """All hyper-parameters of the network.

    Paper values unless marked "decision" (see docs/design.md for the reasons).
    """

    variant: str = "light"
    # --- backbone (Sec. 4 impl. details / supplement "Light-weight variant")
    backbone: str = "vgg_light"  # "resnet_fpn" (full, ResNet-18 style FPN) or "vgg_light"
    d_model: int = 128  # attention channels: 256 full, 128 light
    fine_dim: int = 64  # channels of the 1/2 feature map (decision: 128 full, 64 light)
    # --- attention blocks (Sec. 3.1-3.3)
    n_blocks: int = 2  # interleaved self/cross block pairs: 4 full, 2 light
    n_heads: int = 8
    mlp_ratio: float = 2.0  # hidden width of the FFN's MLP (decision, note 2)
    dwconv_kernel: int = 3  # depth-wise conv kernel of the FFN (decision, note 2)
    pool: int = 4  # 1/8 -> 1/32 average pooling factor (decision, note 1: a 4x4 pool)
    # --- flow (Sec. 3.2.1)
    flow_hidden: int = 128  # width of the convolutional flow decoder (decision, note 3)
    # --- affine field (Sec. 3.2.2, supplement)
    window: int = 4  # l: side of the non-overlapping windows at 1/8
    top_ratio: float = 0.5  # fraction of most certain points per window used in the fit
    scale_range: tuple[float, float] = (0.5, 4.0)
    shear_range: tuple[float, float] = (-0.5, 0.5)
    rotation_range: tuple[float, float] = (-1.0471975511965976, 1.0471975511965976)  # +-pi/3
    # --- deformable local attention (Sec. 3.2.3)
    patch_factor: int = 2  # alpha: target patch is alpha*l tokens wide (decision, note 7)
    # --- matching (Sec. 3.4)
    temperature: float = 10.0  # tau on features scaled by 1/sqrt(C) (decision, note 9: LoFTR's 1/0.1)
    match_threshold: float = 0.2
    border_rm: int = 2  # coarse cells removed at the (valid) image border, LoFTR-family default
    fine_window: int = 5  # w at 1/2 resolution
    fine_hidden: int = 64
    # decision (extension, not in the paper): refinement passes. Each pass after the first re-centres
    # the target window on the refined point and regresses the remaining residual; 1 is the paper's
    # single pass. Shipped weights carry the value validated for them (docs/design.md).
    fine_iterations: int = 1
    # --- ablation switches (Tab. 3 and the regularization table)
    use_local_attention: bool = True
    use_selective_fusion: bool = True
    use_affine: bool = True  # False: rectangular (translation-only) target patches
    use_affine_regularization: bool = True
    # --- inference bounds
    max_matches: int | None = None  # keep the most confident coarse matches when set

    def replace(self, **overrides) -> ModelConfig:
        """A copy with fields replaced; unknown names raise :class:`UserError`."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise UserError(f"unknown model option(s): {', '.join(unknown)}")
        out = dataclasses.replace(self, **overrides)
        for key in NETWORK_INFERENCE_FIELDS:  # the network's inference options a weights file may store
            check_option(key, getattr(out, key))
        return out

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: The paper's variants (main paper Sec. 3.6 and supplement Sec. "Light-weight variant").
PRESETS: dict[str, ModelConfig] = {
    "full": ModelConfig(
        variant="full",
        backbone="resnet_fpn",
        d_model=256,
        fine_dim=128,
        n_blocks=4,
        n_heads=8,
        mlp_ratio=2.0,
        flow_hidden=128,
    ),
    "light": ModelConfig(variant="light"),
}


def model_config(variant: str = "light", **overrides) -> ModelConfig:
    """The preset ``variant`` ("full" or "light") with ``overrides`` applied."""
    if variant not in PRESETS:
        raise UserError(f"unknown variant {variant!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[variant].replace(**overrides) if overrides else PRESETS[variant]


def config_from_dict(values: dict) -> ModelConfig:
    """A :class:`ModelConfig` from :meth:`ModelConfig.to_dict`'s output as stored in files (JSON lists
    back to tuples; ``variant`` picks the preset; a ``prewarp`` field of files written before the
    prewarp moved to the matcher layer is dropped)."""
    values = dict(values)
    values.pop("prewarp", None)
    variant = values.pop("variant", "light")
    return model_config(variant, **{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})
