"""Model weights: fp16 safetensors with the network config and the validated inference defaults in
the metadata; the shipped files; :func:`build_model`, the network built from a file."""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path

import torch

from .errors import UserError
from .options import (
    INFERENCE_FIELDS,
    MATCHER_INFERENCE_FIELDS,
    NETWORK_INFERENCE_FIELDS,
    check_option,
)

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"

#: Config fields that change tensor shapes or the computation: a file must agree on them.
ARCH_FIELDS = (
    "backbone",
    "d_model",
    "fine_dim",
    "n_blocks",
    "n_heads",
    "mlp_ratio",
    "dwconv_kernel",
    "flow_hidden",
    "window",
    "patch_factor",
    "fine_window",
    "fine_hidden",
    "use_local_attention",
    "use_selective_fusion",
)


def default_weights_path(variant: str) -> Path:
    return WEIGHTS_DIR / f"affineformer-{variant}.safetensors"


def resolve_weights(variant: str, weights: str | os.PathLike | None) -> Path | None:
    """The file that ``weights`` names: "default" -> the shipped file of ``variant`` (None, with a
    warning, while it does not exist), None -> None (random initialisation), else the path. An unknown
    ``variant`` raises :class:`UserError` before any file is looked at."""
    from .model import model_config

    model_config(variant)
    if weights is None:
        return None
    if weights == "default":
        path = default_weights_path(variant)
        if path.is_file():
            return path
        warnings.warn(
            f"no shipped weights for the {variant!r} variant yet: using random initialisation", stacklevel=3
        )
        return None
    return Path(weights)


def build_model(variant: str = "light", weights: str | os.PathLike | None = "default", **overrides):
    """The network (:class:`~affineformer.model.AffineFormer`) of the paper's ``variant`` ("full" or
    "light"), in eval mode.

    Args:
        weights: "default" (the weights shipped in the package for this variant; random initialisation
            with a warning until they exist), None (random), or a path to a ``.safetensors`` /
            checkpoint file.
        overrides: fields of :class:`~affineformer.model.ModelConfig` (ablation switches, threshold...).
    The file's validated network-level inference defaults (:data:`NETWORK_INFERENCE_FIELDS`: the
    coarse threshold and the refinement passes) apply unless ``overrides`` name them; the matcher
    layer's (the prewarp) are read by :class:`affineformer.Matcher`.
    """
    from .model import AffineFormer, model_config

    path = resolve_weights(variant, weights)
    state, cfg, meta = _read_weights(path) if path is not None else (None, {}, {})  # one read
    defaults = _inference_from_metadata(meta, path)
    settings = {**{k: v for k, v in defaults.items() if k in NETWORK_INFERENCE_FIELDS}, **overrides}
    model = AffineFormer(model_config(variant, **settings))
    if path is not None:
        _load_state(model, state, cfg, path)
        if meta.get("caveat"):
            warnings.warn(f"{Path(path).name}: {meta['caveat']}", stacklevel=2)
    return model.eval()


def read_caveat(path: str | os.PathLike) -> str | None:
    """The caveat a ``.safetensors`` file carries (metadata "caveat", e.g. "an early training stage,
    below the light variant"), which :func:`build_model` prints as a warning; None without one."""
    return _read_metadata(path).get("caveat") or None


def set_caveat(path: str | os.PathLike, caveat: str | None) -> Path:
    """Rewrite the ``.safetensors`` file at ``path`` with ``caveat`` (None or "": without one)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"weights file not found: {path}")
    state, meta = _read_safetensors(path)
    meta.pop("caveat", None)
    if caveat:
        meta["caveat"] = str(caveat)
    return _write_safetensors(state, meta, path)


def matcher_fields(defaults: dict) -> dict:
    """The matcher-layer entries (:data:`MATCHER_INFERENCE_FIELDS`) of a dict of inference defaults."""
    return {k: v for k, v in defaults.items() if k in MATCHER_INFERENCE_FIELDS}


def matcher_defaults(path: str | os.PathLike | None) -> dict:
    """The matcher-layer inference defaults (:data:`MATCHER_INFERENCE_FIELDS`) of the weights file at
    ``path`` ({} for None, random weights, or a file without them)."""
    return matcher_fields(read_inference_defaults(path) if path is not None else {})


def save_weights(
    model: torch.nn.Module,
    path: str | os.PathLike,
    extra_metadata: dict | None = None,
    inference: dict | None = None,
) -> Path:
    """Write ``model``'s state dict as fp16 safetensors (float tensors halved), atomically.

    ``inference``: validated inference defaults (keys of :data:`INFERENCE_FIELDS`) stored with the file.
    """
    state = {
        k: (v.detach().half() if v.is_floating_point() else v.detach()).contiguous().cpu()
        for k, v in model.state_dict().items()
    }
    meta = {"format": "affineformer", "config": json.dumps(model.config.to_dict())}
    meta.update({k: str(v) for k, v in (extra_metadata or {}).items()})
    if inference:
        meta["inference"] = json.dumps(_check_inference(inference, path))
    return _write_safetensors(state, meta, Path(path))


def _check_inference(values: dict, path) -> dict:
    """``values`` if every key is an inference field and every value lies in its range (the ranges of
    :mod:`affineformer.options`, which the matcher and the model config check too), else
    :class:`UserError` naming the file and the setting."""
    unknown = sorted(set(values) - set(INFERENCE_FIELDS))
    if unknown:
        raise UserError(f"{path}: unknown inference setting(s) {', '.join(unknown)}")
    for key, value in values.items():
        check_option(key, value, f"{path}: inference setting {key}")
    return dict(values)


def read_inference_defaults(path: str | os.PathLike) -> dict:
    """The validated inference defaults stored in a ``.safetensors`` file ({} when it has none)."""
    try:
        meta = _read_metadata(path)
    except UserError:  # an unreadable file gets its one-line error from read_state_dict
        return {}
    return _inference_from_metadata(meta, path)


def _inference_from_metadata(meta: dict, path) -> dict:
    """The validated inference defaults in a file's metadata ``meta`` ({} without them)."""
    try:
        values = json.loads(meta["inference"]) if "inference" in meta else {}
    except ValueError:
        return {}
    return _check_inference(values, path) if isinstance(values, dict) else {}


def _read_metadata(path: str | os.PathLike) -> dict:
    """The metadata of a ``.safetensors`` file ({} for other files and missing ones; UserError if
    corrupt)."""
    path = Path(path)
    if path.suffix != ".safetensors" or not path.is_file():
        return {}
    return _read_safetensors(path, tensors=False)[1]


def set_inference_defaults(path: str | os.PathLike, inference: dict) -> Path:
    """Rewrite the ``.safetensors`` file at ``path`` with ``inference`` as its inference defaults."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"weights file not found: {path}")
    state, meta = _read_safetensors(path)
    meta["inference"] = json.dumps(_check_inference(inference, path))
    return _write_safetensors(state, meta, path)


def _read_safetensors(path: Path, tensors: bool = True) -> tuple[dict[str, torch.Tensor], dict]:
    """Tensors (``{}`` unless ``tensors``) and metadata of a ``.safetensors`` file; UserError if corrupt."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = dict(f.metadata() or {})
            state = {k: f.get_tensor(k) for k in f.keys()} if tensors else {}
    except Exception as exc:  # safetensors raises several types for corrupt files
        raise UserError(
            f"cannot read weights file {path}: not a valid safetensors file ({type(exc).__name__})"
        ) from None
    return state, meta


def _write_safetensors(state: dict, meta: dict, path: Path) -> Path:
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        save_file(state, tmp, metadata=meta)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600 files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def interpolate_weights(
    path_a: str | os.PathLike, path_b: str | os.PathLike, alpha: float, output: str | os.PathLike
) -> Path:
    """Write ``(1 - alpha) * A + alpha * B`` of two ``.safetensors`` files of the same network to
    ``output`` (fp16; integer tensors such as BatchNorm's step counters from ``B``; A's metadata).

    Weight-space interpolation between a model and its fine-tuned version (WiSE-FT); alpha 0 gives A,
    1 gives B.
    """
    a, meta = _read_safetensors(Path(path_a))
    b, _ = _read_safetensors(Path(path_b))
    if a.keys() != b.keys() or any(a[k].shape != b[k].shape for k in a):
        raise UserError(f"{path_a} and {path_b} hold different networks")
    mixed = {
        k: ((1.0 - alpha) * a[k].float() + alpha * b[k].float()).to(a[k].dtype) if a[k].is_floating_point()
        else b[k].clone()
        for k in a
    }
    return _write_safetensors(mixed, meta, Path(output))


def read_variant(path: str | os.PathLike) -> str | None:
    """The model variant ("light", "full") a ``.safetensors`` file was saved for (its config
    metadata); None for other files or a file without it."""
    try:
        variant = json.loads(_read_metadata(path).get("config", "{}")).get("variant")
    except (ValueError, AttributeError):
        return None
    return variant if isinstance(variant, str) else None


def choose_variant(variant: str | None, weights: str | os.PathLike | None) -> str:
    """The variant a command builds: ``variant`` when given, else the one the weights file at
    ``weights`` was saved for (:func:`read_variant`), else "light" (also for "default" and None)."""
    if variant:
        return variant
    if weights is not None and str(weights).lower() not in ("default", "none") and Path(weights).is_file():
        return read_variant(weights) or "light"
    return "light"


def read_state_dict(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """State dict and config dict (may be empty) of a ``.safetensors`` file or a torch/Lightning ckpt."""
    state, cfg, _ = _read_weights(path)
    return state, cfg


def _read_weights(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict, dict]:
    """:func:`read_state_dict`'s state dict and config, and the file's metadata ({} for a checkpoint)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"weights file not found: {path}")
    if path.suffix == ".safetensors":
        state, meta = _read_safetensors(path)
        cfg = json.loads(meta["config"]) if "config" in meta else {}
        return state, cfg, meta
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise UserError(
            f"cannot read weights file {path}: not a valid checkpoint ({type(exc).__name__})"
        ) from None
    if isinstance(obj, dict) and "state_dict" in obj:
        cfg = (
            obj.get("hyper_parameters", {}).get("model_config", {})
            if isinstance(obj.get("hyper_parameters"), dict)
            else {}
        )
        obj = {
            k.removeprefix("model."): v for k, v in obj["state_dict"].items() if k.startswith("model.")
        } or obj["state_dict"]
        return obj, cfg, {}
    if not isinstance(obj, dict):
        raise UserError(f"cannot read weights file {path}: unexpected content")
    return obj, {}, {}


def load_weights(model: torch.nn.Module, path: str | os.PathLike) -> None:
    """Load weights into ``model`` (cast to its dtype); clear one-line errors on any mismatch."""
    _load_state(model, *read_state_dict(path), path)


def _load_state(model: torch.nn.Module, state: dict, cfg: dict, path) -> None:
    """:func:`load_weights` on a state dict and config already read from ``path``."""
    mine = model.config.to_dict()
    diff = [k for k in ARCH_FIELDS if k in cfg and cfg[k] != mine[k]]
    if diff:
        what = ", ".join(f"{k}={cfg[k]!r} (model has {mine[k]!r})" for k in diff)
        raise UserError(f"weights file {path} was saved for another architecture: {what}")
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad_shape = sorted(k for k in set(own) & set(state) if own[k].shape != state[k].shape)
    if missing or unexpected or bad_shape:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
        if bad_shape:
            parts.append(f"{len(bad_shape)} with other shapes (e.g. {bad_shape[0]})")
        raise UserError(f"weights file {path} does not fit the model: " + "; ".join(parts))
    model.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})
