"""Run matchers over a benchmark with one protocol, summarise, print and save the results.

Every method sees the same pairs, the same images and the same estimator. Pairs are loaded once
and given to every method in turn; each call of ``match`` is timed (wall clock, seconds per pair).
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import ransac
from ..geometry import homography_transfer_error
from ..methods.base import Method
from . import metrics
from .benchmarks import Benchmark, HomographyPair, PosePair

PRECISION_THRESHOLDS = (5e-4, 1e-4)


@dataclass
class EvalConfig:
    """Protocol settings shared by all methods.

    ``pose_threshold_px``: RANSAC threshold of the essential matrix (0.5 px, divided by the mean
    focal length for OpenCV); ``homography_threshold_px``: of ``findHomography`` (3 px);
    ``confidence``: RANSAC confidence (0.99999); ``top_k``: keep at most this many matches by score
    before estimation (None: all; the LoFTR HPatches protocol uses 1000).
    """

    estimator: str = "opencv"
    pose_threshold_px: float = 0.5
    homography_threshold_px: float = 3.0
    confidence: float = 0.99999
    top_k: int | None = None


@dataclass
class MethodRecord:
    """Per-pair results of one method."""

    name: str
    pairs: list[str] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    rot_errors: list[float] = field(default_factory=list)
    trans_errors: list[float] = field(default_factory=list)
    precision: dict[float, list[float]] = field(default_factory=lambda: {t: [] for t in PRECISION_THRESHOLDS})
    num_matches: list[int] = field(default_factory=list)
    num_inliers: list[int] = field(default_factory=list)
    num_correct: list[int] = field(default_factory=list)  # homography: matches within 3 px of the GT
    seconds: list[float] = field(default_factory=list)
    hom_precision: list[float] = field(default_factory=list)  # homography: share of matches within 3 px
    nonoverlap: list[tuple[str, int]] = field(default_factory=list)  # pairs of different scenes


#: A homography match is correct when the GT homography maps its point 0 within this many pixels of point 1.
CORRECT_PX = 3.0


def _top_k(keypoints0, keypoints1, scores, k: int | None):
    if k is None or len(scores) <= k:
        return keypoints0, keypoints1, scores
    order = np.argsort(-scores, kind="stable")[:k]
    return keypoints0[order], keypoints1[order], scores[order]


def evaluate_pair(
    method: Method, pair: PosePair | HomographyPair, cfg: EvalConfig, rec: MethodRecord
) -> None:
    """Match one pair with ``method``, estimate the model, append the errors to ``rec``."""
    t0 = time.perf_counter()
    k0, k1, sc = method.match(pair.image0, pair.image1)
    seconds = time.perf_counter() - t0
    k0, k1, sc = _top_k(
        np.asarray(k0, np.float64), np.asarray(k1, np.float64), np.asarray(sc, np.float64), cfg.top_k
    )
    if not pair.info.get("overlap", True):  # different scenes: every match is wrong, count them
        rec.nonoverlap.append((pair.name, len(k0)))
        return
    rec.seconds.append(seconds)
    rec.pairs.append(pair.name)
    rec.num_matches.append(len(k0))
    if isinstance(pair, PosePair):
        e0, e1 = pair.to_eval_frame(k0, k1)
        est = ransac.fit(
            e0, e1, "essential", cfg.pose_threshold_px, cfg.confidence, K0=pair.K0, K1=pair.K1,
            estimator=cfg.estimator,
        )
        r_err, t_err = metrics.relative_pose_error(
            pair.T_0to1, None if est is None else est.R, None if est is None else est.t
        )
        rec.rot_errors.append(r_err)
        rec.trans_errors.append(t_err)
        rec.errors.append(max(r_err, t_err))
        rec.num_inliers.append(0 if est is None else int(est.inliers.sum()))
        for t in PRECISION_THRESHOLDS:
            rec.precision[t].append(metrics.epipolar_precision(e0, e1, pair.K0, pair.K1, pair.T_0to1, t))
    else:
        est = ransac.fit(
            k0, k1, "homography", cfg.homography_threshold_px, cfg.confidence, estimator=cfg.estimator
        )
        h, w = pair.image0.shape[:2]
        rec.errors.append(metrics.corner_error(None if est is None else est.matrix, pair.H_0to1, w, h))
        correct = homography_transfer_error(pair.H_0to1, k0, k1) < CORRECT_PX
        rec.num_correct.append(int(np.sum(correct)))
        rec.hom_precision.append(float(np.mean(correct)) if len(correct) else 0.0)


def evaluate(benchmark: Benchmark, methods: Sequence[Method], cfg: EvalConfig, progress: bool = True) -> dict:
    """Run every method on every pair of ``benchmark``; returns the results dict (see :func:`summarise`)."""
    records = {m.name: MethodRecord(m.name) for m in methods}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(benchmark) * len(methods),
            desc=benchmark.name,
            unit="match",
            file=sys.stderr,
            leave=False,
        )
    try:
        for pair in benchmark:
            for m in methods:
                evaluate_pair(m, pair, cfg, records[m.name])
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return summarise(benchmark, records, cfg)


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def per_scene_auc(pairs: Sequence[str], errors: np.ndarray) -> dict[str, dict]:
    """Pose AUC per scene, for pair names ``"scene/..."``: ``{scene: {"pairs", "auc@5", "auc@10",
    "auc@20"}}`` (percent), scenes in first-seen order; empty when the names carry no scene."""
    errors = np.asarray(errors, dtype=np.float64)
    groups: dict[str, list[int]] = {}
    for k, name in enumerate(pairs):
        if "/" in name:
            groups.setdefault(name.split("/", 1)[0], []).append(k)
    out = {}
    for scene, idx in groups.items():
        aucs = metrics.error_auc(errors[idx], metrics.POSE_THRESHOLDS)
        out[scene] = {"pairs": len(idx), **{f"auc@{t:g}": 100.0 * v for t, v in aucs.items()}}
    return out


def summarise(benchmark: Benchmark, records: dict[str, MethodRecord], cfg: EvalConfig) -> dict:
    """Results dict (JSON-ready: failed pairs have ``null`` errors).

    ``{"benchmark", "task", "num_pairs", "config", "methods": {name: {...}}}``; pose methods have
    ``auc@5``, ``auc@10``, ``auc@20`` (percent), ``precision@5e-4``, ``precision@1e-4`` (percent),
    homography methods ``auc@1px``, ``auc@3px``, ``auc@5px``, ``auc@10px``, ``correct@3px`` (mean
    number of matches within 3 px of the ground-truth homography) and ``precision@3px`` (their mean
    share, percent); benchmarks with pairs of different scenes add ``nonoverlap_matches`` (mean
    matches returned there) and ``nonoverlap_per_pair``; all have
    ``num_matches`` (mean), ``seconds_per_pair`` (mean), ``failed`` (count) and ``per_pair``
    (``pair``, ``error``, ``num_matches``, ``seconds`` and, for pose, ``rot_error``, ``trans_error``);
    pose benchmarks of several scenes add ``per_scene`` (:func:`per_scene_auc`).
    """
    task = benchmark.task
    out_methods = {}
    for name, rec in records.items():
        errs = np.asarray(rec.errors, dtype=np.float64)
        m: dict = {}
        if task == "pose":
            for t, v in metrics.error_auc(errs, metrics.POSE_THRESHOLDS).items():
                m[f"auc@{t:g}"] = 100.0 * v
            for t in PRECISION_THRESHOLDS:
                m[f"precision@{t:g}"] = 100.0 * float(np.mean(rec.precision[t])) if rec.precision[t] else 0.0
        else:
            for t, v in metrics.error_auc(errs, metrics.HOMOGRAPHY_THRESHOLDS).items():
                m[f"auc@{t:g}px"] = 100.0 * v
            m["correct@3px"] = float(np.mean(rec.num_correct)) if rec.num_correct else 0.0
            m["precision@3px"] = 100.0 * float(np.mean(rec.hom_precision)) if rec.hom_precision else 0.0
        m["num_matches"] = float(np.mean(rec.num_matches)) if rec.num_matches else 0.0
        m["seconds_per_pair"] = float(np.mean(rec.seconds)) if rec.seconds else 0.0
        m["failed"] = int(np.sum(~np.isfinite(errs)))
        if rec.nonoverlap:
            m["nonoverlap_matches"] = float(np.mean([n for _, n in rec.nonoverlap]))
            m["nonoverlap_per_pair"] = [{"pair": p, "num_matches": n} for p, n in rec.nonoverlap]
        per_pair = []
        for i, p in enumerate(rec.pairs):
            row = {
                "pair": p,
                "error": _finite_or_none(rec.errors[i]),
                "num_matches": rec.num_matches[i],
                "seconds": rec.seconds[i],
            }
            if task == "pose":
                row["rot_error"] = _finite_or_none(rec.rot_errors[i])
                row["trans_error"] = _finite_or_none(rec.trans_errors[i])
                row["num_inliers"] = rec.num_inliers[i]
            else:
                row["num_correct"] = rec.num_correct[i]
            per_pair.append(row)
        m["per_pair"] = per_pair
        if task == "pose":
            scenes = per_scene_auc(rec.pairs, errs)
            if len(scenes) > 1:
                m["per_scene"] = scenes
        out_methods[name] = m
    nonoverlap = max((len(r.nonoverlap) for r in records.values()), default=0)
    return {
        "benchmark": benchmark.name,
        "task": task,
        "num_pairs": len(benchmark) - nonoverlap,
        "num_nonoverlap_pairs": nonoverlap,
        "total_pairs": benchmark.total,
        "config": {
            "estimator": cfg.estimator,
            "pose_threshold_px": cfg.pose_threshold_px,
            "homography_threshold_px": cfg.homography_threshold_px,
            "confidence": cfg.confidence,
            "top_k": cfg.top_k,
            "corner_convention": "corner pixel centres (0,0)..(W-1,H-1)",
        },
        "methods": out_methods,
    }


def format_table(results: dict) -> str:
    """Plain-text table of a results dict, one row per method."""
    pose = results["task"] == "pose"
    if pose:
        cols = [
            ("AUC@5", "auc@5"),
            ("AUC@10", "auc@10"),
            ("AUC@20", "auc@20"),
            ("P@5e-4", "precision@0.0005"),
            ("P@1e-4", "precision@0.0001"),
        ]
    else:
        cols = [
            ("AUC@1px", "auc@1px"),
            ("AUC@3px", "auc@3px"),
            ("AUC@5px", "auc@5px"),
            ("AUC@10px", "auc@10px"),
            ("ok@3px", "correct@3px"),
            ("P@3px", "precision@3px"),
        ]
    cols += [("#matches", "num_matches"), ("failed", "failed"), ("s/pair", "seconds_per_pair")]
    if results.get("num_nonoverlap_pairs"):
        cols.append(("#m/no-ovl", "nonoverlap_matches"))
    names = list(results["methods"])
    w0 = max([len("method")] + [len(n) for n in names])
    header = "method".ljust(w0) + "".join(f"{c:>10}" for c, _ in cols)
    extra = results.get("num_nonoverlap_pairs")
    lines = [
        f"{results['benchmark']} ({results['task']}), {results['num_pairs']} pairs"
        + (f" + {extra} pairs of different scenes (#m/no-ovl: mean matches there)" if extra else "")
        + f", estimator {results['config']['estimator']}",
        header,
        "-" * len(header),
    ]
    for n in names:
        m = results["methods"][n]
        cells = []
        for _label, k in cols:
            v = m[k]
            if k == "failed":
                cells.append(f"{int(v):>10d}")
            elif k in ("num_matches", "correct@3px", "nonoverlap_matches"):
                cells.append(f"{v:>10.0f}")
            elif k == "seconds_per_pair":
                cells.append(f"{v:>10.3f}")
            else:
                cells.append(f"{v:>10.1f}")
        lines.append(n.ljust(w0) + "".join(cells))
    scenes = next((m["per_scene"] for m in results["methods"].values() if "per_scene" in m), None)
    if scenes:
        lines.append("per scene, pose AUC@5 / @10 / @20:")
        heads = [f"{sc} ({v['pairs']})" for sc, v in scenes.items()]
        width = max(len(h) for h in heads) + 2
        lines.append("method".ljust(w0) + "".join(h.rjust(width) for h in heads))
        for n in names:
            cells = [
                "{:.1f} / {:.1f} / {:.1f}".format(*(v[f"auc@{t}"] for t in (5, 10, 20))).rjust(width)
                for v in results["methods"][n].get("per_scene", {}).values()
            ]
            lines.append(n.ljust(w0) + "".join(cells))
    return "\n".join(lines)


def plot_curves(results: dict, path: str | Path) -> None:
    """Error-recall curves (fraction of pairs with error below x) of every method, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    pose = results["task"] == "pose"
    xmax = 20.0 if pose else 10.0
    fig = Figure(figsize=(6, 4.5), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    x = np.linspace(0.0, xmax, 401)
    for name, m in results["methods"].items():
        errs = np.array(
            [np.inf if r["error"] is None else r["error"] for r in m["per_pair"]], dtype=np.float64
        )
        recall = (errs[None, :] <= x[:, None]).mean(axis=1) if errs.size else np.zeros_like(x)
        ax.plot(x, recall, label=name)
    ax.set_xlim(0, xmax)
    ax.set_ylim(0, 1)
    ax.set_xlabel("pose error (deg)" if pose else "mean corner error (px)")
    ax.set_ylabel("fraction of pairs")
    ax.set_title(f"{results['benchmark']} {results['task']} ({results['num_pairs']} pairs)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(str(path), format="png")


def save_results(results: dict, output_dir: str | Path) -> list[Path]:
    """Write ``results.json`` and ``error_recall.png`` into ``output_dir`` (created if needed).

    Both files are written to a staging folder first and moved into place only when both exist,
    so an interrupted run leaves no partial output.
    """
    from .io import atomic_save_json

    out = Path(output_dir)
    if out.exists() and not out.is_dir():
        from ..errors import UserError

        raise UserError(f"--output must be a folder: {out} is a file")
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".eval-", dir=out))
    try:
        atomic_save_json(stage / "results.json", results)
        plot_curves(results, stage / "error_recall.png")
        final = []
        for name in ("results.json", "error_recall.png"):
            (stage / name).replace(out / name)
            final.append(out / name)
        return final
    finally:
        shutil.rmtree(stage, ignore_errors=True)
