"""Training configuration: one YAML file with the sections ``model``, ``data``, ``loss``, ``optim`` and
``trainer``, each checked against a frozen dataclass (unknown keys and wrong types raise
:class:`~affineformer.errors.UserError`).

Example (``configs/synthetic-light.yaml`` is a complete one)::

    model: {variant: light}                  # any ModelConfig field can be overridden here
    data:
      batch_size: 2
      train:
        - {type: synthetic, weight: 1.0, length: 1000, size: [256, 256]}
    loss: {lambda_cs: 1.0, lambda_flow: 0.1}
    optim: {lr: 1.0e-3, warmup: 3, warmup_unit: epoch, milestones: [8, 12, 16, 20, 24]}
    trainer: {max_epochs: 30}
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import UserError
from .losses import LossConfig

UNITS = ("step", "epoch")


def _coerce(section: str, name: str, value: Any, hint: Any) -> Any:
    """Check ``value`` against the type ``hint`` of field ``section.name``; ints are accepted as floats."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(section, name, value, arg)
            except UserError as exc:
                errors.append(exc)
        raise errors[0]
    if hint is Any:
        return value
    bad = UserError(f"{section}.{name}: expected {getattr(hint, '__name__', hint)}, got {value!r}")
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise bad
        (inner, *_) = typing.get_args(hint) or (Any,)
        items = [_coerce(section, name, v, inner) for v in value]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        return dict(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if hint is str:
        if not isinstance(value, str):
            raise bad
        return value
    return value


def section_from_dict(cls: type, values: dict | None, section: str):
    """Instantiate dataclass ``cls`` from a mapping; unknown keys / wrong types -> UserError."""
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise UserError(f"config section {section!r} must be a mapping, got {type(values).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise UserError(f"unknown option(s) in section {section!r}: {', '.join(map(str, unknown))}")
    kwargs = {k: _coerce(section, k, v, hints[k]) for k, v in values.items()}
    return cls(**kwargs)


def _tuplify(value: Any) -> Any:
    """YAML lists -> tuples (dataset sizes, ranges), recursively; dicts kept."""
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuplify(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class ModelSection:
    """``variant`` ("light" | "full") plus overrides of :class:`affineformer.model.ModelConfig`."""

    variant: str = "light"
    overrides: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, values: dict | None) -> ModelSection:
        values = dict(values or {})
        variant = values.pop("variant", "light")
        section = cls(variant=str(variant), overrides=_tuplify(values))
        section.model_config()  # validates names and the variant
        return section

    def model_config(self):
        from ..model import model_config

        return model_config(self.variant, **self.overrides)

    def to_dict(self) -> dict:
        return {"variant": self.variant, **self.overrides}


@dataclass(frozen=True)
class DatasetSpec:
    """One dataset: its ``type`` for :func:`affineformer.data.build_dataset` and its keyword
    arguments, plus three keys of ours:

    - ``weight``: probability (relative) that a batch is drawn from this dataset;
    - ``samples_per_scene``: sample scene-balanced (a scene uniformly, then a pair in it) and count
      ``scenes x samples_per_scene`` pairs per epoch (LoFTR: 100 MegaDepth, 200 ScanNet);
    - ``optional``: skip the dataset with a warning when it cannot be built (e.g. a missing folder).

    String arguments may use ``${VAR}`` / ``${VAR:-default}`` environment variables and ``~``
    (expanded when the dataset is built), so configs carry no machine-specific paths.
    """

    type: str
    weight: float = 1.0
    samples_per_scene: int | None = None
    optional: bool = False
    kwargs: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, values: dict, where: str) -> DatasetSpec:
        if not isinstance(values, dict) or "type" not in values:
            raise UserError(f"{where}: each dataset needs a mapping with a 'type' key")
        values = dict(values)
        kind = values.pop("type")
        weight = _coerce(where, "weight", values.pop("weight", 1.0), float)
        if weight <= 0:
            raise UserError(f"{where}: weight must be > 0, got {weight}")
        per_scene = _coerce(where, "samples_per_scene", values.pop("samples_per_scene", None), int | None)
        optional = _coerce(where, "optional", values.pop("optional", False), bool)
        from ..data import DATASET_TYPES

        if str(kind).lower() not in DATASET_TYPES:
            expected = ", ".join(DATASET_TYPES)
            raise UserError(f"{where}: unknown dataset type {kind!r}; expected one of {expected}")
        return cls(type=str(kind).lower(), weight=weight, samples_per_scene=per_scene, optional=optional,
                   kwargs=_tuplify(values))

    def to_dict(self) -> dict:
        out = {"type": self.type, "weight": self.weight}
        if self.samples_per_scene is not None:
            out["samples_per_scene"] = self.samples_per_scene
        if self.optional:
            out["optional"] = True
        return out | {k: _listify(v) for k, v in self.kwargs.items()}


_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def expand_value(value: Any, environ: dict[str, str]) -> Any:
    """Expand ``${VAR}``, ``${VAR:-default}`` and a leading ``~`` in strings (recursively in tuples /
    dicts). An unset variable without default raises :class:`UserError`."""
    if isinstance(value, tuple | list):
        return type(value)(expand_value(v, environ) for v in value)
    if isinstance(value, dict):
        return {k: expand_value(v, environ) for k, v in value.items()}
    if not isinstance(value, str):
        return value

    def sub(match: re.Match) -> str:
        name, default = match.group(1), match.group(2)
        if name in environ and environ[name] != "":
            return environ[name]
        if default is None:
            raise UserError(f"environment variable {name} is not set (used in the data config)")
        return default

    out = _VAR.sub(sub, value)
    return os.path.expanduser(out) if out.startswith("~") else out


def _listify(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_listify(v) for v in value]
    if isinstance(value, dict):
        return {k: _listify(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class DataSection:
    """Datasets and loading. Each batch comes from one dataset, drawn with probability proportional
    to its ``weight`` (image sizes and geometry types may differ between datasets).
    ``samples_per_epoch`` (None: the sum of the dataset lengths) fixes the epoch length, which the
    epoch-based LR schedule refers to."""

    train: tuple[DatasetSpec, ...] = ()
    val: tuple[DatasetSpec, ...] = ()
    batch_size: int = 2
    val_batch_size: int | None = None
    num_workers: int = 0
    samples_per_epoch: int | None = None
    pin_memory: bool = False

    @classmethod
    def from_dict(cls, values: dict | None) -> DataSection:
        values = dict(values or {})
        specs = {}
        for key in ("train", "val"):
            raw = values.pop(key, None) or []
            if isinstance(raw, dict):
                raw = [raw]
            if not isinstance(raw, list):
                raise UserError(f"data.{key} must be a list of datasets")
            specs[key] = tuple(DatasetSpec.from_dict(v, f"data.{key}[{n}]") for n, v in enumerate(raw))
        section = section_from_dict(cls, values, "data")
        section = dataclasses.replace(section, **specs)
        if section.batch_size < 1:
            raise UserError("data.batch_size must be >= 1")
        return section

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["train"] = [s.to_dict() for s in self.train]
        out["val"] = [s.to_dict() for s in self.val]
        return out


@dataclass(frozen=True)
class OptimSection:
    """AdamW and the learning-rate schedule: linear warm-up from ``warmup_start_ratio * lr`` over
    ``warmup`` (in ``warmup_unit``), then ``lr`` multiplied by ``gamma`` at each of ``milestones`` (in
    ``milestone_unit``). ``interval``: the scheduler is stepped every optimizer "step" or every
    "epoch" (then both units must be "epoch")."""

    lr: float = 1e-3
    weight_decay: float = 0.1
    betas: tuple[float, ...] = (0.9, 0.999)
    warmup: float = 0.0
    warmup_unit: str = "step"
    warmup_start_ratio: float = 0.1
    milestones: tuple[float, ...] = ()
    milestone_unit: str = "epoch"
    gamma: float = 0.5
    interval: str = "step"

    def __post_init__(self) -> None:
        for name in ("warmup_unit", "milestone_unit", "interval"):
            if getattr(self, name) not in UNITS:
                raise UserError(f"optim.{name} must be 'step' or 'epoch', got {getattr(self, name)!r}")
        if self.interval == "epoch" and "step" in (self.warmup_unit, self.milestone_unit):
            raise UserError("optim.interval 'epoch' needs warmup_unit and milestone_unit 'epoch'")
        if self.lr <= 0 or not 0.0 <= self.warmup_start_ratio <= 1.0 or self.warmup < 0:
            raise UserError("optim: lr must be > 0, warmup >= 0 and warmup_start_ratio in [0, 1]")
        if len(self.betas) != 2:
            raise UserError("optim.betas must have two values")


@dataclass(frozen=True)
class TrainerSection:
    """Lightning Trainer settings. ``precision`` "auto": bf16-mixed on GPU, 32-true on CPU.
    ``max_steps`` counts optimizer steps in total (a resumed run continues to it).
    ``ema_decay``: keep an exponential moving average of the weights (and BatchNorm statistics) with
    this decay per optimizer step (Lightning's ``EMAWeightAveraging``); validation, checkpoints'
    ``state_dict`` and so the exported weights then hold the average (the raw weights travel in the
    checkpoint for resuming). Not in the paper: at batch 1 on a CPU the raw weights random-walk from
    step to step (docs/weights.md, stage 4), and the average removes that noise."""

    max_epochs: int = 30
    max_steps: int = -1
    max_minutes: float | None = None  # wall-clock budget: stop cleanly (and write last.ckpt) after it
    accelerator: str = "auto"
    devices: int | str = 1
    num_nodes: int = 1
    precision: str = "auto"
    gradient_clip_val: float = 0.5
    accumulate_grad_batches: int = 1
    log_every_n_steps: int = 5
    checkpoint_every_n_steps: int = 1000
    keep_checkpoints: int = 3
    val_every_n_steps: int | None = None
    limit_val_batches: int | float = 1.0
    find_unused_parameters: bool | None = None  # DDP; None: True only when a loss term is switched off
    tensorboard: bool = False
    progress_bar: bool = True
    seed: int = 0
    ema_decay: float | None = None

    def __post_init__(self) -> None:
        if self.ema_decay is not None and not 0.0 < self.ema_decay < 1.0:
            raise UserError(f"trainer.ema_decay must be in (0, 1) or null, got {self.ema_decay}")
        if self.accelerator not in ("auto", "cpu", "gpu", "cuda", "mps"):
            raise UserError(f"trainer.accelerator must be auto, cpu or gpu, got {self.accelerator!r}")
        if self.log_every_n_steps < 1 or self.checkpoint_every_n_steps < 1:
            raise UserError("trainer.log_every_n_steps and checkpoint_every_n_steps must be >= 1")


@dataclass(frozen=True)
class TrainConfig:
    """The whole training recipe."""

    model: ModelSection = field(default_factory=ModelSection)
    data: DataSection = field(default_factory=DataSection)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimSection = field(default_factory=OptimSection)
    trainer: TrainerSection = field(default_factory=TrainerSection)

    @classmethod
    def from_dict(cls, values: dict | None) -> TrainConfig:
        values = dict(values or {})
        unknown = sorted(set(values) - {"model", "data", "loss", "optim", "trainer"})
        if unknown:
            raise UserError(f"unknown config section(s): {', '.join(map(str, unknown))}")
        loss_values = values.get("loss") or {}
        if not isinstance(loss_values, dict):
            raise UserError("config section 'loss' must be a mapping")
        return cls(
            model=ModelSection.from_dict(values.get("model")),
            data=DataSection.from_dict(values.get("data")),
            loss=section_from_dict(LossConfig, loss_values, "loss"),
            optim=section_from_dict(OptimSection, values.get("optim"), "optim"),
            trainer=section_from_dict(TrainerSection, values.get("trainer"), "trainer"),
        )

    def to_dict(self) -> dict:
        """Plain dict (YAML-friendly) that :meth:`from_dict` reads back."""
        return {
            "model": self.model.to_dict(),
            "data": self.data.to_dict(),
            "loss": _listify(dataclasses.asdict(self.loss)),
            "optim": _listify(dataclasses.asdict(self.optim)),
            "trainer": dataclasses.asdict(self.trainer),
        }

    def replace(self, section: str, **changes) -> TrainConfig:
        """A copy with fields of one section replaced (e.g. ``replace("trainer", max_steps=10)``)."""
        return dataclasses.replace(self, **{section: dataclasses.replace(getattr(self, section), **changes)})


def load_config(path: str | Path) -> TrainConfig:
    """Read and validate a YAML training config.

    A config may start from another one: ``base: other.yaml`` (relative to its own folder). Its
    mappings then merge into the base's key by key, at any depth; every other value, lists included
    (e.g. ``data.train``), replaces the base's value as a whole.
    """
    return TrainConfig.from_dict(read_config_values(path))


def read_config_values(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """The raw mapping of a YAML config with its ``base:`` chain resolved (see :func:`load_config`)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise UserError(f"config file not found: {path}")
    if path.resolve() in _seen:
        raise UserError(f"{path}: 'base:' chain loops back to this file")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise UserError(f"cannot parse {path}: {str(exc).splitlines()[0]}") from None
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise UserError(f"{path} must hold a mapping with sections model, data, loss, optim, trainer")
    base = values.pop("base", None)
    if base is None:
        return values
    if not isinstance(base, str):
        raise UserError(f"{path}: 'base' must be a file name, got {base!r}")
    return _merge(read_config_values(path.parent / base, (*_seen, path.resolve())), values)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
