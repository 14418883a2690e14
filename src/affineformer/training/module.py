"""LightningModule: model + ground truth + losses + AdamW with the warm-up / multi-step schedule."""

from __future__ import annotations

import math

import lightning as L
import torch

from ..errors import UserError
from ..model import AffineFormer
from ..model.config import config_from_dict
from ..model.matching import mutual_nearest_matches
from .config import OptimSection, _listify, section_from_dict
from .losses import LossConfig, total_loss
from .schedule import WarmupMultiStep
from .supervision import (
    coarse_ground_truth,
    epipolar_lines,
    fine_ground_truth,
    fine_offsets,
    flow_ground_truth,
    has_tracks,
    line_distance,
)


def sample_fine_matches(
    pred: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    gt: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    max_matches: int,
    min_gt: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Coarse matches ``(b, i, j)`` on which the fine loss is computed during training.

    At most ``max_matches`` in total: a random subset of the predicted matches ``pred`` plus at least
    ``min(min_gt, #gt)`` random ground-truth matches ``gt`` (more when predictions are few), so the
    refiner sees correct coarse matches from the first step on (LoFTR pads predictions with GT).
    """
    n_pred, n_gt = pred[0].numel(), gt[0].numel()
    n_gt_keep = min(n_gt, max(min_gt, max_matches - n_pred))
    n_pred_keep = min(n_pred, max(0, max_matches - n_gt_keep))
    device = gt[0].device
    pick_pred = torch.randperm(n_pred, device=device)[:n_pred_keep]
    pick_gt = torch.randperm(n_gt, device=device)[:n_gt_keep]
    return tuple(torch.cat([p[pick_pred], g[pick_gt]]) for p, g in zip(pred, gt, strict=True))


class AffineFormerModule(L.LightningModule):
    """Trains :class:`~affineformer.model.AffineFormer` with the losses of Sec. 3.5.

    Args:
        model_config: :class:`~affineformer.model.ModelConfig` fields as a dict (``variant`` included).
        loss: :class:`~affineformer.training.losses.LossConfig` fields. optim: ``OptimSection`` fields.
        steps_per_epoch: optimizer steps per epoch for epoch-valued schedule settings (None: from the
            trainer's data module or dataloader).

    The checkpoint stores ``model_config`` in its hyper-parameters and the weights under ``model.``,
    which :func:`affineformer.weights.read_state_dict` understands.
    """

    def __init__(self, model_config: dict, loss: dict | None = None, optim: dict | None = None,
                 steps_per_epoch: float | None = None) -> None:
        super().__init__()
        cfg = config_from_dict(model_config)
        self.save_hyperparameters({"model_config": _listify(cfg.to_dict()), "loss": dict(loss or {}),
                                   "optim": _listify(dict(optim or {})), "steps_per_epoch": steps_per_epoch})
        self.model = AffineFormer(cfg)
        self.loss_cfg = section_from_dict(LossConfig, loss, "loss")
        self.optim_cfg = section_from_dict(OptimSection, optim, "optim")
        self._steps_per_epoch = steps_per_epoch

    def on_fit_start(self) -> None:
        """Say once how BatchNorm statistics are computed: with several processes they must be synced
        (``sync_batchnorm``; at batch 1 per device a rank's own statistics come from two images)."""
        world = self.trainer.world_size
        synced = any(isinstance(m, torch.nn.SyncBatchNorm) for m in self.modules())
        if world > 1 and self.trainer.is_global_zero:
            state = "synchronised" if synced else "per process (PyTorch syncs BatchNorm on GPUs only)"
            print(f"BatchNorm statistics {state} across {world} processes", flush=True)

    # ----------------------------------------------------------------- losses
    def compute_losses(self, batch: dict) -> dict[str, torch.Tensor]:
        """Forward the model on ``batch`` and return ``total_loss``'s dict plus ``num_gt`` matches."""
        cfg = self.loss_cfg
        feats = self.model.extract(batch)
        hw0, hw1 = feats["hw0_c"], feats["hw1_c"]
        coarse_gt = coarse_ground_truth(batch, hw0, hw1, feats["mask0_c"], feats["mask1_c"], dense=cfg.coarse)
        flow_gt = flow_ground_truth(batch, hw0, hw1) if cfg.flow else None
        fine = None
        if cfg.fine and has_tracks(batch):
            fine = self._fine_on_tracks(feats, coarse_gt, batch)
        elif cfg.fine:
            pred = mutual_nearest_matches(feats["conf_matrix"].detach(), cfg.fine_pred_threshold, hw0, hw1,
                                          feats["mask0_c"], feats["mask1_c"])
            gt_ids = (coarse_gt["b_ids"], coarse_gt["i_ids"], coarse_gt["j_ids"])
            b, i, j = sample_fine_matches((pred["b_ids"], pred["i_ids"], pred["j_ids"]), gt_ids,
                                          cfg.fine_max_matches, cfg.fine_min_gt)
            ref = self.model.refine(feats, b, i, j)
            offset_gt, valid = fine_ground_truth(batch, b, ref["keypoints0"], ref["center1"],
                                                 self.model.fine_radius_px)
            fine = {"offset": ref["offset"], "offset_gt": offset_gt, "valid": valid}
        out = total_loss(cfg, feats, coarse_gt, flow_gt, fine)
        out["num_gt"] = torch.tensor(float(coarse_gt["b_ids"].numel()), device=out["loss"].device)
        return out

    def _fine_on_tracks(self, feats: dict, coarse_gt: dict, batch: dict) -> dict:
        """Fine supervision of a batch with sparse tracks (real footage, no depth).

        ``L_f`` on up to ``fine_max_matches`` ground-truth matches, each refined from its track's
        image-0 end (the only points whose target is known); ``L_epi`` on up to as many predicted
        matches whose coarse target lies within ``R`` of its epipolar line (farther ones are wrong at
        the coarse level, which ``L_ce`` handles).
        """
        cfg, radius = self.loss_cfg, self.model.fine_radius_px
        n_gt = coarse_gt["b_ids"].numel()
        pick = torch.randperm(n_gt, device=coarse_gt["b_ids"].device)[: cfg.fine_max_matches]
        b, i, j = (coarse_gt[k][pick] for k in ("b_ids", "i_ids", "j_ids"))
        ref = self.model.refine(feats, b, i, j, keypoints0=coarse_gt["track0"][pick])
        offset_gt, valid = fine_offsets(coarse_gt["track1"][pick], ref["center1"], radius)
        fine = {"offset": ref["offset"], "offset_gt": offset_gt, "valid": valid, "radius": radius}
        if cfg.lambda_epi > 0:
            pred = mutual_nearest_matches(feats["conf_matrix"].detach(), cfg.fine_pred_threshold,
                                          feats["hw0_c"], feats["hw1_c"], feats["mask0_c"], feats["mask1_c"])
            keep = torch.randperm(pred["b_ids"].numel(), device=b.device)[: cfg.fine_max_matches]
            pb, pi, pj = (pred[k][keep] for k in ("b_ids", "i_ids", "j_ids"))
            ref_p = self.model.refine(feats, pb, pi, pj)
            lines = epipolar_lines(ref_p["keypoints0"], pb, batch)  # once for both distances
            fine["epi_distance"] = line_distance(lines, ref_p["keypoints1"])
            fine["epi_valid"] = line_distance(lines, ref_p["center1"]) < radius
        return fine

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        out = self.compute_losses(batch)
        bs = batch["image0"].shape[0]
        self.log("loss", out["loss"].detach(), on_step=True, on_epoch=False, prog_bar=True, batch_size=bs)
        logs = {k: v.detach() for k, v in out.items() if k not in ("loss", "num_gt")}
        logs["num_gt"] = float(out["num_gt"])
        logs["lr"] = float(self.trainer.optimizers[0].param_groups[0]["lr"])
        self.log_dict(logs, on_step=True, on_epoch=False, batch_size=bs)
        if not torch.isfinite(out["loss"]):
            raise FloatingPointError(f"non-finite loss at step {self.global_step}: "
                                     + ", ".join(f"{k}={v.item():.4g}" for k, v in out.items()))
        return out["loss"]

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        out = self.compute_losses(batch)
        bs = batch["image0"].shape[0]
        self.log_dict({f"val_{k}": v.detach() for k, v in out.items()}, on_step=False, on_epoch=True,
                      batch_size=bs, sync_dist=True)

    # -------------------------------------------------------------- optimizer
    def steps_per_epoch(self) -> float:
        """Optimizer steps per epoch (for epoch-valued warm-up and milestones)."""
        if self._steps_per_epoch is not None:
            return float(self._steps_per_epoch)
        trainer = self.trainer
        accumulate = max(1, trainer.accumulate_grad_batches)
        dm = trainer.datamodule
        if dm is not None and hasattr(dm, "batches_per_epoch"):
            return math.ceil(dm.batches_per_epoch(trainer.world_size) / accumulate)
        if trainer.train_dataloader is None:
            trainer.fit_loop.setup_data()
        batches = trainer.num_training_batches
        if not math.isfinite(batches):
            raise UserError("cannot tell the epoch length of an iterable dataset: use step units in `optim`")
        return math.ceil(batches / accumulate)

    def configure_optimizers(self):
        cfg = self.optim_cfg
        opt = torch.optim.AdamW(self.parameters(), lr=cfg.lr, betas=tuple(cfg.betas),
                                weight_decay=cfg.weight_decay)
        needs_epochs = cfg.interval == "step" and "epoch" in (cfg.warmup_unit, cfg.milestone_unit)
        spe = self.steps_per_epoch() if needs_epochs else 1.0
        sched = torch.optim.lr_scheduler.LambdaLR(opt, WarmupMultiStep(cfg, spe))
        schedule = {"scheduler": sched, "interval": cfg.interval, "frequency": 1}
        return {"optimizer": opt, "lr_scheduler": schedule}
