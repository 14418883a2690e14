"""Training driver: builds the Lightning Trainer (checkpoints, CSV / TensorBoard logs, DDP, precision)
from a :class:`~affineformer.training.config.TrainConfig` and runs or resumes it.

Output folder layout::

    DIR/config.yaml                      the resolved config of the run
    DIR/checkpoints/last.ckpt            newest state (weights, optimizer, scheduler, step)
    DIR/checkpoints/step0001000.ckpt     every ``trainer.checkpoint_every_n_steps``
    DIR/logs/version_N/metrics.csv       ``step``, ``loss``, each term, ``lr`` (one version per run/resume)
"""

from __future__ import annotations

import os
import warnings
from datetime import timedelta
from pathlib import Path

from ..errors import UserError
from .config import TrainConfig

LAST = "last.ckpt"


def checkpoint_dir(output: str | os.PathLike) -> Path:
    return Path(output) / "checkpoints"


def resolve_accelerator(name: str) -> str:
    """"auto" -> "gpu" when CUDA is available, else "cpu"."""
    import torch

    if name == "auto":
        return "gpu" if torch.cuda.is_available() else "cpu"
    return "gpu" if name == "cuda" else name


def resolve_precision(precision: str, accelerator: str) -> str:
    """"auto" -> bf16 mixed precision on GPU (fp16 mixed where bf16 is unsupported), fp32 on CPU."""
    import torch

    if precision != "auto":
        return precision
    if accelerator == "gpu":
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "32-true"


def sync_batchnorm(accelerator: str, strategy) -> bool:
    """One set of BatchNorm statistics over all processes of a multi-GPU run (LoFTR-family trainers do
    the same; at batch 1 per GPU a rank's own statistics come from two images). PyTorch's SyncBatchNorm
    runs on GPUs only ("SyncBatchNorm layers only work with GPU modules"), so a CPU run keeps per-process
    statistics, and says so when it starts."""
    return accelerator == "gpu" and strategy != "auto"


def _strategy(cfg: TrainConfig, accelerator: str, devices, num_nodes: int):
    multi = num_nodes > 1 or (isinstance(devices, int) and devices > 1)
    if not multi:
        return "auto"
    from lightning.pytorch.strategies import DDPStrategy

    backend = "gloo" if accelerator == "cpu" else None
    find_unused = cfg.trainer.find_unused_parameters
    if find_unused is None:  # an ablation without some loss term may leave parameters without gradient
        loss = cfg.loss
        find_unused = not (loss.coarse and loss.fine and loss.spatial_softmax and loss.flow)
    return DDPStrategy(find_unused_parameters=find_unused, process_group_backend=backend)


def _last_checkpoint_callback(path: Path, every_n_steps: int):
    """Keeps ``path`` (``last.ckpt``) current: every ``every_n_steps`` and at the step where
    ``max_steps`` stops training (both inside the batch loop, so a mid-epoch state resumes
    cleanly), else at the end of training (epochs exhausted). Owning this file, rather than
    ModelCheckpoint's ``save_last``, avoids ``last-v1.ckpt`` copies and an end-of-fit overwrite."""
    from lightning.pytorch.callbacks import Callback

    class LastCheckpoint(Callback):
        def __init__(self) -> None:
            self.saved_step = -1

        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            step = trainer.global_step
            due = step % every_n_steps == 0 or 0 < trainer.max_steps <= step
            if due and self.saved_step != step:
                trainer.save_checkpoint(str(path))
                self.saved_step = step

        def on_train_end(self, trainer, pl_module) -> None:
            if self.saved_step != trainer.global_step:
                trainer.save_checkpoint(str(path))
                self.saved_step = trainer.global_step

    return LastCheckpoint()


def _weight_average_callback(decay: float):
    """Lightning's ``EMAWeightAveraging`` (weights and buffers, every optimizer step), except that it
    leaves the raw weights in the model when training ends. Lightning copies the average into the
    model there, so a ``last.ckpt`` written at the end (a time limit or the last epoch) would store
    the average as the raw weights too and a ``--resume`` would continue from the average. The
    average still reaches the checkpoints' ``state_dict``, hence ``--export-weights``."""
    from lightning.pytorch.callbacks import EMAWeightAveraging

    class RawAtEnd(EMAWeightAveraging):
        def on_train_end(self, trainer, pl_module) -> None:
            pass

    return RawAtEnd(decay=decay)


def _loggers(output: Path, cfg: TrainConfig) -> list:
    from lightning.pytorch.loggers import CSVLogger

    loggers = [CSVLogger(str(output), name="logs", flush_logs_every_n_steps=cfg.trainer.log_every_n_steps)]
    if cfg.trainer.tensorboard:
        try:
            from lightning.pytorch.loggers import TensorBoardLogger

            loggers.append(TensorBoardLogger(str(output), name="tensorboard"))
        except ImportError:  # Lightning raises ModuleNotFoundError when tensorboard(X) is missing
            warnings.warn("tensorboard is not installed: only CSV logs are written", stacklevel=2)
    return loggers


def _write_config(output: Path, cfg: TrainConfig) -> None:
    import yaml

    output.mkdir(parents=True, exist_ok=True)
    (output / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def build_trainer(cfg: TrainConfig, output: Path):
    """The Lightning Trainer for ``cfg`` writing to ``output``."""
    import lightning as L
    from lightning.pytorch.callbacks import ModelCheckpoint, TQDMProgressBar

    t = cfg.trainer
    accelerator = resolve_accelerator(t.accelerator)
    ckpt = ModelCheckpoint(
        dirpath=str(checkpoint_dir(output)), filename="step{step:07d}", auto_insert_metric_name=False,
        every_n_train_steps=t.checkpoint_every_n_steps, save_last=False, save_top_k=t.keep_checkpoints,
        monitor="step", mode="max",
    )
    # the average first, so that a checkpoint written at a step holds that step's average
    callbacks = [] if t.ema_decay is None else [_weight_average_callback(t.ema_decay)]
    callbacks += [ckpt, _last_checkpoint_callback(checkpoint_dir(output) / LAST, t.checkpoint_every_n_steps)]
    if t.progress_bar:
        callbacks.append(TQDMProgressBar(refresh_rate=1))
    has_val = bool(cfg.data.val)
    strategy = _strategy(cfg, accelerator, t.devices, t.num_nodes)
    return L.Trainer(
        accelerator=accelerator, devices=t.devices, num_nodes=t.num_nodes,
        strategy=strategy,
        sync_batchnorm=sync_batchnorm(accelerator, strategy),
        precision=resolve_precision(t.precision, accelerator),
        max_epochs=t.max_epochs, max_steps=t.max_steps,
        max_time=None if t.max_minutes is None else timedelta(minutes=t.max_minutes),
        gradient_clip_val=t.gradient_clip_val, accumulate_grad_batches=t.accumulate_grad_batches,
        log_every_n_steps=t.log_every_n_steps, callbacks=callbacks, logger=_loggers(output, cfg),
        enable_progress_bar=t.progress_bar, use_distributed_sampler=False,
        val_check_interval=t.val_every_n_steps if has_val else None,
        check_val_every_n_epoch=None if (has_val and t.val_every_n_steps) else 1,
        limit_val_batches=t.limit_val_batches if has_val else 0, num_sanity_val_steps=0,
        default_root_dir=str(output),
    )


def train(
    cfg: TrainConfig,
    output: str | os.PathLike,
    *,
    resume: bool = False,
    init_weights: str | os.PathLike | None = None,
    export_path: str | os.PathLike | None = None,
) -> Path:
    """Train (or, with ``resume``, continue) the run in ``output``; returns the last checkpoint path.

    ``cfg.trainer.max_steps`` is the total number of optimizer steps, also across a resume.
    ``init_weights``: start from these model weights (``.safetensors`` or checkpoint) with a fresh
    optimizer. ``export_path``: also write the final model as fp16 safetensors there.
    """
    import lightning as L

    from ..weights import load_weights
    from .data import PairDataModule
    from .module import AffineFormerModule

    output = Path(output)
    last = checkpoint_dir(output) / LAST
    if resume and not last.is_file():
        raise UserError(f"nothing to resume: {last} does not exist")
    if not resume and last.is_file():
        raise UserError(f"{output} already holds a run ({last}); pass --resume or choose another --output")
    if resume and init_weights is not None:
        raise UserError("--init-weights and --resume exclude each other (resume restores the weights)")
    L.seed_everything(cfg.trainer.seed, workers=True, verbose=False)
    module = AffineFormerModule(cfg.model.to_dict(), loss=_plain(cfg.loss), optim=_plain(cfg.optim))
    if init_weights is not None:
        load_weights(module.model, init_weights)
    data = PairDataModule(cfg.data, seed=cfg.trainer.seed)
    trainer = build_trainer(cfg, output)
    if trainer.global_rank == 0:
        _write_config(output, cfg)
    trainer.fit(module, datamodule=data, ckpt_path=str(last) if resume else None)
    if export_path is not None and trainer.global_rank == 0:
        from .export import export_weights

        export_weights(last, export_path)
    return last


def _plain(section) -> dict:
    import dataclasses

    from .config import _listify

    return _listify(dataclasses.asdict(section))
