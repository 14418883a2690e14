"""Evaluation benchmarks: the common pair types, lazy pair lists and the registry.

Pose benchmarks yield :class:`PosePair`, homography benchmarks :class:`HomographyPair`. A pair holds
the grayscale images exactly as every method sees them, and the ground truth in the frame in which
the protocol evaluates (``docs/conventions.md`` pixel convention throughout).

The benchmarks themselves live beside this module, imported on use by :func:`build_benchmark`:

- :mod:`.readers`: ``megadepth-1500``, ``scannet-1500`` (pose) and ``hpatches`` (homography), readers
  of the upstream evaluation layouts (each layout is documented there).
- :mod:`.real`: ``real``, real photographs with COLMAP pseudo ground truth split by scene into
  ``val`` and ``test``, plus pairs of different scenes (built by ``scripts/build_real_benchmark.py``).
- :mod:`.synthetic`: the procedural ``synthetic`` pose and homography benchmarks (fixed seeds,
  held-out textures, graded difficulty).

``max_pairs`` keeps that many pairs evenly spread over the list, so a short run still covers every
scene and difficulty. :func:`validation_benchmarks` is the set that inference rules and weights are
chosen on (never a benchmark's test pairs).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserError

POSE_BENCHMARKS = ("real", "megadepth-1500", "scannet-1500", "synthetic", "synthetic-plaza")
HOMOGRAPHY_BENCHMARKS = ("hpatches", "synthetic", "synthetic-rotated", "synthetic-zoom")


@dataclass
class PosePair:
    """One relative-pose pair.

    ``image0/1``: ``(H, W)`` float32 in [0, 1], what methods see. ``scale0/1``: ``(sx, sy)``
    evaluation-frame pixels per image pixel (1 when evaluated in the image frame). ``K0/1``
    ``(3, 3)`` in the evaluation frame; ``T_0to1`` ``(4, 4)`` world-to-camera relative pose.
    """

    name: str
    image0: np.ndarray
    image1: np.ndarray
    K0: np.ndarray
    K1: np.ndarray
    T_0to1: np.ndarray
    scale0: np.ndarray = field(default_factory=lambda: np.ones(2))
    scale1: np.ndarray = field(default_factory=lambda: np.ones(2))
    info: dict = field(default_factory=dict)

    def to_eval_frame(self, keypoints0: np.ndarray, keypoints1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map image pixels to evaluation-frame pixels: ``x = (x' + 0.5) * s - 0.5``."""
        return (
            (np.asarray(keypoints0, dtype=np.float64) + 0.5) * self.scale0 - 0.5,
            (np.asarray(keypoints1, dtype=np.float64) + 0.5) * self.scale1 - 0.5,
        )


@dataclass
class HomographyPair:
    """One homography pair: images as methods see them and ``H_0to1`` ``(3, 3)`` between their
    pixels; the corner error uses the size of ``image0``."""

    name: str
    image0: np.ndarray
    image1: np.ndarray
    H_0to1: np.ndarray
    info: dict = field(default_factory=dict)


class Benchmark:
    """A list of pairs loaded lazily: ``len(b)``, ``b[i]`` and iteration."""

    name: str = ""
    task: str = ""

    def __init__(self, keys: Sequence, max_pairs: int | None = None) -> None:
        self.keys = list(subsample(list(keys), max_pairs))
        self.total = len(keys)

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, i: int):
        return self.load(self.keys[i])

    def __iter__(self) -> Iterator:
        for k in self.keys:
            yield self.load(k)

    def load(self, key):  # pragma: no cover - overridden
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.name} ({self.task}): {len(self)} of {self.total} pairs"


def subsample(items: list, max_pairs: int | None) -> list:
    """``max_pairs`` items evenly spread over ``items`` (all when None or larger)."""
    if max_pairs is None or max_pairs >= len(items):
        return items
    if max_pairs < 1:
        raise UserError(f"--max-pairs must be at least 1, got {max_pairs}")
    idx = np.unique(np.round(np.linspace(0, len(items) - 1, max_pairs)).astype(np.int64))
    return [items[i] for i in idx]


def resize_scale_matrix(sx: float, sy: float) -> np.ndarray:
    """``(3, 3)`` map from resized pixels to original pixels for ``(sx, sy)`` original pixels per
    resized pixel: ``x = (x' + 0.5) * sx - 0.5``."""
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def _gray(sample_image) -> np.ndarray:
    """``(1, H, W)`` tensor or ``(H, W)`` array -> ``(H, W)`` float32 NumPy."""
    a = sample_image.numpy() if hasattr(sample_image, "numpy") else np.asarray(sample_image)
    return np.ascontiguousarray(a.reshape(a.shape[-2:]), dtype=np.float32)


# ----------------------------------------------------------------------------- factory


def build_benchmark(
    task: str,
    name: str,
    data_root: str | Path | None = None,
    max_pairs: int | None = None,
    pairs: str | Path | None = None,
    cache_dir: str | Path | None = None,
    split: str = "test",
) -> Benchmark:
    """Benchmark ``name`` for ``task`` ("pose" or "homography"); UserError for unknown names or a
    missing ``data_root`` where one is needed. ``pairs``: pair-list file/folder (MegaDepth, ScanNet);
    ``split``: "val", "test" or "all" (real; ``data_root`` is its cache, default
    ``~/.cache/affineformer/real``)."""
    name = name.lower()
    if task == "pose":
        from .readers import MegaDepth1500, ScanNet1500
        from .synthetic import SyntheticPose

        if name == "real":
            from .real import RealPose

            return RealPose(data_root, split=split, max_pairs=max_pairs)
        if name == "megadepth-1500":
            if data_root is None:
                raise UserError("megadepth-1500 needs --data-root")
            return MegaDepth1500(data_root, scene_info=pairs, max_pairs=max_pairs)
        if name == "scannet-1500":
            if data_root is None:
                raise UserError("scannet-1500 needs --data-root")
            return ScanNet1500(data_root, pairs=pairs, max_pairs=max_pairs)
        if name == "synthetic":
            return SyntheticPose(max_pairs=max_pairs, cache_dir=cache_dir)
        if name == "synthetic-plaza":
            from .synthetic import PLAZA_POSE_SEED

            return SyntheticPose(
                seed=PLAZA_POSE_SEED, max_pairs=max_pairs, cache_dir=cache_dir, family="plaza"
            )
        raise UserError(f"unknown pose benchmark {name!r}; expected one of {', '.join(POSE_BENCHMARKS)}")
    if task == "homography":
        from .readers import HPatches
        from .synthetic import SyntheticHomography

        if name == "hpatches":
            if data_root is None:
                raise UserError("hpatches needs --data-root (the folder of the sequences)")
            return HPatches(data_root, max_pairs=max_pairs)
        if name == "synthetic":
            return SyntheticHomography(data_root=data_root, max_pairs=max_pairs)
        if name == "synthetic-rotated":
            from .synthetic import ROTATED_HOMOGRAPHY_SEED

            return SyntheticHomography(
                seed=ROTATED_HOMOGRAPHY_SEED, data_root=data_root, max_pairs=max_pairs, rotated=True
            )
        if name == "synthetic-zoom":
            from .synthetic import ZOOM_HOMOGRAPHY_SEED

            return SyntheticHomography(
                seed=ZOOM_HOMOGRAPHY_SEED, data_root=data_root, max_pairs=max_pairs, zoom=True
            )
        raise UserError(
            f"unknown homography benchmark {name!r}; expected one of {', '.join(HOMOGRAPHY_BENCHMARKS)}"
        )
    raise UserError(f"unknown task {task!r}")


#: Scene stream of the validation pairs (the synthetic benchmarks use 150001 / 150002).
VALIDATION_SEED = 777
VALIDATION_CACHE = Path("~/.cache/affineformer/validation").expanduser()
TRAINING_PHOTOS = Path("~/.cache/affineformer/photos/train-permissive.txt").expanduser()


def validation_benchmarks(
    pose_pairs: int = 24,
    homography_pairs: int = 24,
    nonoverlap: bool = True,
    cache_dir: str | Path = VALIDATION_CACHE,
    seed: int = VALIDATION_SEED,
) -> dict[str, Benchmark]:
    """The validation pairs: ``"real-val"`` (the real ``val`` scenes, with their pairs of different
    scenes when ``nonoverlap``), ``"rendered-777"`` (``pose_pairs`` rendered scenes of stream 777,
    kept in ``cache_dir``) and ``"photo-homography-777"`` (``homography_pairs`` homographies of the
    permissive training photos, stream 777); ``seed`` picks another stream for the last two (their
    names carry it), for a round that needs pairs earlier rounds have not seen. UserError when the
    real scenes or the photos are missing."""
    from .real import RealPose
    from .synthetic import SyntheticHomography, SyntheticPose

    if not TRAINING_PHOTOS.is_file():
        raise UserError(f"{TRAINING_PHOTOS} not found: run python scripts/fetch_training_photos.py first")
    return {
        "real-val": RealPose(split="val", nonoverlap=nonoverlap),
        f"rendered-{seed}": SyntheticPose(seed=seed, max_pairs=pose_pairs, cache_dir=str(cache_dir)),
        f"photo-homography-{seed}": SyntheticHomography(
            seed=seed, data_root=TRAINING_PHOTOS, max_pairs=homography_pairs
        ),
    }


def evaluate_validation(benches: dict[str, Benchmark], methods: list, seconds: bool = False) -> dict:
    """Every method (distinct ``name``s) on every benchmark of ``benches`` (one
    :func:`affineformer.evaluation.runner.evaluate` run each: pairs given to the methods in turn),
    printing one line per benchmark and method (AUCs, mean matches and, with ``seconds``, seconds per
    pair). Returns ``{method name: {benchmark: row}}``, a row being the runner's metrics without its
    per-pair lists, plus ``num_pairs``."""
    from .runner import EvalConfig, evaluate

    results: dict = {m.name: {} for m in methods}
    width = max(len(m.name) for m in methods)
    for name, bench in benches.items():
        r = evaluate(bench, methods, EvalConfig(top_k=None), progress=False)
        for m in methods:
            lists = ("per_pair", "nonoverlap_per_pair")
            row = {k: v for k, v in r["methods"][m.name].items() if k not in lists}
            row["num_pairs"] = len(r["methods"][m.name]["per_pair"])
            results[m.name][name] = row
            keys = ("auc@5", "auc@10", "auc@20") if "auc@10" in row else ("auc@1px", "auc@3px", "auc@5px")
            line = f"{name:22s} {m.name:{width}s} " + " ".join(f"{k} {row[k]:5.1f}" for k in keys)
            line += f" matches {row['num_matches']:6.0f}"
            if seconds:
                line += f" s/pair {row['seconds_per_pair']:.3f}"
            print(line, flush=True)
    return results
