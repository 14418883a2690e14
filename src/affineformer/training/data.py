"""Data loading for training: datasets named in the config, mixed by weight, one dataset per batch.

Batches never mix datasets, so a batch is either all-homography or all-depth (what
:func:`affineformer.training.supervision.warp_points` dispatches on) and datasets may use different sizes.
Under DDP each rank draws its own batches (seeded by rank and epoch); Lightning's distributed
sampler is therefore switched off (``use_distributed_sampler=False``).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Iterator, Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader, Dataset, Sampler

from ..errors import UserError
from .config import DataSection, DatasetSpec, expand_value


def build_datasets(
    specs: Sequence[DatasetSpec], environ: dict[str, str] | None = None
) -> tuple[list[DatasetSpec], list[Dataset]]:
    """Instantiate each spec with :func:`affineformer.data.build_dataset` (environment variables in
    its arguments expanded). Optional specs that fail are skipped with a warning; returns the specs
    kept and their datasets."""
    from ..data import build_dataset

    environ = dict(os.environ) if environ is None else environ
    kept, datasets = [], []
    for spec in specs:
        try:
            ds = build_dataset(spec.type, **expand_value(spec.kwargs, environ))
            if len(ds) == 0:
                raise UserError(f"dataset {spec.type!r} is empty")
        except UserError as exc:
            if not spec.optional:
                raise
            warnings.warn(f"skipping optional dataset {spec.type!r}: {exc}", stacklevel=2)
            continue
        kept.append(spec)
        datasets.append(ds)
    if specs and not datasets:
        raise UserError("none of the configured datasets could be built")
    return kept, datasets


def scene_groups(ds: Dataset) -> list[np.ndarray]:
    """Item indices of each scene of ``ds`` (MegaDepth's ``pair_scene``, ScanNet's scene ids)."""
    if hasattr(ds, "pair_scene"):
        scene = np.asarray(ds.pair_scene)
    elif isinstance(getattr(ds, "names", None), np.ndarray) and ds.names.ndim == 2:
        scene = ds.names[:, 0] * 1000 + ds.names[:, 1]
    else:
        raise UserError(f"{type(ds).__name__} has no scene information: remove samples_per_scene")
    order = np.argsort(scene, kind="stable")
    _, starts = np.unique(scene[order], return_index=True)
    return [g for g in np.split(order, starts[1:]) if len(g)]


class MixedBatchSampler(Sampler[list[int]]):
    """Batches of indices into ``ConcatDataset(datasets)``: each batch picks one dataset with
    probability proportional to ``weights`` and ``batch_size`` items of it uniformly (with
    replacement, as LoFTR's scene-balanced sampler).

    Args:
        lengths: length of each dataset. weights: sampling weight of each.
        groups: per dataset None (uniform items) or its scenes' item indices (a scene is drawn
            uniformly, then an item of it: scene-balanced sampling).
        samples_per_epoch: pairs per epoch over all ranks. rank, world_size: DDP position.
        seed: base seed; epoch ``e`` of rank ``r`` uses ``(seed, r, e)``. start_epoch: first epoch
            (a resumed run continues the sequence); each ``__iter__`` advances the epoch.
    """

    def __init__(
        self, lengths: Sequence[int], weights: Sequence[float], batch_size: int, samples_per_epoch: int,
        rank: int = 0, world_size: int = 1, seed: int = 0, start_epoch: int = 0,
        groups: Sequence[list[np.ndarray] | None] | None = None,
    ) -> None:
        if len(lengths) != len(weights) or not lengths:
            raise ValueError("lengths and weights must be non-empty and of equal length")
        self.lengths = [int(n) for n in lengths]
        self.offsets = [0]
        for n in self.lengths[:-1]:
            self.offsets.append(self.offsets[-1] + n)
        self.weights = torch.tensor([float(w) for w in weights], dtype=torch.float64)
        self.batch_size = int(batch_size)
        self.num_batches = max(1, math.ceil(samples_per_epoch / (batch_size * world_size)))
        self.rank, self.seed, self.epoch = int(rank), int(seed), int(start_epoch)
        self.groups = list(groups) if groups is not None else [None] * len(self.lengths)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.num_batches

    def __iter__(self) -> Iterator[list[int]]:
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.rank * 10_007 + self.epoch)
        self.epoch += 1
        choice = torch.multinomial(self.weights, self.num_batches, replacement=True, generator=gen)
        for d in choice.tolist():
            groups = self.groups[d]
            if groups is None:
                items = torch.randint(self.lengths[d], (self.batch_size,), generator=gen).tolist()
            else:
                scenes = torch.randint(len(groups), (self.batch_size,), generator=gen).tolist()
                picks = [torch.randint(len(groups[g]), (1,), generator=gen).item() for g in scenes]
                items = [int(groups[g][k]) for g, k in zip(scenes, picks, strict=True)]
            yield [self.offsets[d] + i for i in items]


class _GroupedBatches(Sampler[list[int]]):
    """Sequential batches over a ConcatDataset that never cross a dataset boundary (validation)."""

    def __init__(self, lengths: Sequence[int], batch_size: int) -> None:
        self.batches = []
        start = 0
        for n in lengths:
            end = start + n
            self.batches += [list(range(i, min(i + batch_size, end))) for i in range(start, end, batch_size)]
            start += n

    def __len__(self) -> int:
        return len(self.batches)

    def __iter__(self) -> Iterator[list[int]]:
        return iter(self.batches)


class PairDataModule(L.LightningDataModule):
    """Builds the datasets of a :class:`~affineformer.training.config.DataSection` and their loaders."""

    def __init__(self, cfg: DataSection, seed: int = 0) -> None:
        super().__init__()
        if not cfg.train:
            raise UserError("data.train lists no dataset")
        self.cfg = cfg
        self.seed = seed
        self._train: tuple[list[DatasetSpec], list[Dataset]] | None = None
        self._val: list[Dataset] | None = None
        self._groups: list[list[np.ndarray] | None] | None = None

    def _train_sets(self) -> tuple[list[DatasetSpec], list[Dataset]]:
        if self._train is None:
            self._train = build_datasets(self.cfg.train)
            specs, sets = self._train
            self._groups = [scene_groups(d) if s.samples_per_scene else None
                            for s, d in zip(specs, sets, strict=True)]
        return self._train

    def samples_per_epoch(self) -> int:
        """``data.samples_per_epoch``, else the sum over datasets of their length (or
        ``scenes x samples_per_scene`` for scene-balanced ones)."""
        if self.cfg.samples_per_epoch is not None:
            return int(self.cfg.samples_per_epoch)
        specs, sets = self._train_sets()
        return sum(len(g) * s.samples_per_scene if g is not None else len(d)
                   for s, d, g in zip(specs, sets, self._groups, strict=True))

    def batches_per_epoch(self, world_size: int = 1) -> int:
        """Batches each rank runs per epoch."""
        return max(1, math.ceil(self.samples_per_epoch() / (self.cfg.batch_size * world_size)))

    def _loader_kwargs(self) -> dict:
        return {"num_workers": self.cfg.num_workers, "pin_memory": self.cfg.pin_memory,
                "persistent_workers": self.cfg.num_workers > 0}

    def train_dataloader(self) -> DataLoader:
        specs, sets = self._train_sets()
        trainer = self.trainer
        rank, world = (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)
        start_epoch = trainer.current_epoch if trainer is not None else 0
        sampler = MixedBatchSampler(
            [len(d) for d in sets], [s.weight for s in specs], self.cfg.batch_size,
            self.samples_per_epoch(), rank=rank, world_size=world, seed=self.seed, start_epoch=start_epoch,
            groups=self._groups,
        )
        return DataLoader(ConcatDataset(sets), batch_sampler=sampler, **self._loader_kwargs())

    def val_dataloader(self) -> list[DataLoader]:
        if not self.cfg.val:
            return []
        if self._val is None:
            self._val = build_datasets(self.cfg.val)[1]
        bs = self.cfg.val_batch_size or self.cfg.batch_size
        grouped = _GroupedBatches([len(d) for d in self._val], bs)
        return [DataLoader(ConcatDataset(self._val), batch_sampler=grouped, **self._loader_kwargs())]
