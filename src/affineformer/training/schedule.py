"""Learning-rate schedule of the paper's recipes (supplement, "Training settings"): linear warm-up,
then halving at epoch milestones."""

from __future__ import annotations

import bisect

from .config import OptimSection


def lr_factor(count: int, cfg: OptimSection, steps_per_epoch: float) -> float:
    """Multiplier of the base LR after ``count`` scheduler steps.

    ``count`` counts optimizer steps when ``cfg.interval == "step"`` and epochs when it is "epoch";
    ``steps_per_epoch`` converts epoch-valued settings to steps (ignored for ``interval="epoch"``).
    Warm-up: ``r + (1 - r) * t / warmup`` for ``t < warmup`` (``r = warmup_start_ratio``); decay:
    ``gamma ** (number of milestones <= t)``.
    """
    per_unit = {"step": 1.0, "epoch": float(steps_per_epoch)} if cfg.interval == "step" else {"epoch": 1.0}
    t = float(count)
    warmup = cfg.warmup * per_unit[cfg.warmup_unit]
    factor = 1.0
    if warmup > 0 and t < warmup:
        factor = cfg.warmup_start_ratio + (1.0 - cfg.warmup_start_ratio) * t / warmup
    milestones = sorted(m * per_unit[cfg.milestone_unit] for m in cfg.milestones)
    return factor * cfg.gamma ** bisect.bisect_right(milestones, t + 1e-9)


class WarmupMultiStep:
    """Picklable ``lr_lambda`` for ``torch.optim.lr_scheduler.LambdaLR`` (plain attributes only, so
    the scheduler's state dict stores and restores it)."""

    def __init__(self, cfg: OptimSection, steps_per_epoch: float) -> None:
        self.interval = cfg.interval
        self.warmup = cfg.warmup
        self.warmup_unit = cfg.warmup_unit
        self.warmup_start_ratio = cfg.warmup_start_ratio
        self.milestones = list(cfg.milestones)
        self.milestone_unit = cfg.milestone_unit
        self.gamma = cfg.gamma
        self.steps_per_epoch = float(steps_per_epoch)

    def __call__(self, count: int) -> float:
        cfg = OptimSection(
            warmup=self.warmup, warmup_unit=self.warmup_unit, warmup_start_ratio=self.warmup_start_ratio,
            milestones=tuple(self.milestones), milestone_unit=self.milestone_unit, gamma=self.gamma,
            interval=self.interval,
        )
        return lr_factor(count, cfg, self.steps_per_epoch)
