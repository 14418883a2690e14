#!/usr/bin/env python3
"""Probe variants of the track refinement on one mapped (unrefined) model of a rendered sequence.

Each variant refines a fresh copy of ``--model`` (``affineformer reconstruct --refine-tracks 0``'s
``sparse/0``) with the shipped matcher, ``--max-error`` and the extension on, as ``reconstruct``'s
defaults do, and is scored against the sequence's ``gt.json`` like ``affineformer eval sfm`` (pairwise
relative-pose AUC over all image pairs). It prints one line per variant: AUC@5/10/20, median rotation
error, the focal length, observations added, seconds of the refinement, then its bundle adjustments
(iterations and seconds each). The bundle adjustments stop at ``reconstruct``'s ``--ba-tolerance``
unless a variant sets ``tolerance``. A probe informs a round's rule (docs/design.md "SfM defaults");
it decides nothing itself.

    python scripts/probe_track_refinement.py --model runs/x/sparse/0 \\
        --sequence ~/.cache/affineformer/sfm/street_s778_... --variant defaults \\
        --variant views4:extend_views=4 --variant passes2:passes=2 [--output probe.json]
    python scripts/probe_track_refinement.py --model ... --sequence ... --variant defaults \\
        --variant free-dogleg:gauge=free,strategy=dogleg
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from pathlib import Path

#: the variant keys and their types: ``refine_reconstruction``'s keyword arguments
KEYS = {"extend_views": int, "passes": int, "tolerance": float, "gauge": str, "strategy": str}


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME[:key=value,...]`` with keys of :data:`KEYS` -> (name, kwargs)."""
    name, _, rest = text.partition(":")
    kwargs = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key not in KEYS:
            raise SystemExit(f"error: unknown variant key {key!r} (expected one of {', '.join(KEYS)})")
        try:
            kwargs[key] = KEYS[key](value)
        except ValueError:
            kind = KEYS[key].__name__
            raise SystemExit(f"error: variant key {key} needs a {kind}, got {value!r}") from None
    return name, kwargs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, type=Path)
    ap.add_argument("--sequence", required=True, type=Path, help="folder with frames/ and gt.json")
    ap.add_argument("--variant", action="append", required=True, metavar="NAME[:key=value,...]")
    ap.add_argument("--max-error", type=float, default=None, help="default: reconstruct's --max-error")
    ap.add_argument("--output", type=Path, default=None)
    ap.add_argument("--profile", action="store_true",
                    help="print each variant's costliest functions (cProfile)")
    args = ap.parse_args(argv)

    import numpy as np
    import pycolmap

    from affineformer import Matcher
    from affineformer.commands.reconstruct import BA_TOLERANCE, MAX_ERROR
    from affineformer.evaluation.sfm import pairwise_errors, reconstruction_poses, summarize
    from affineformer.sfm import refine

    variants = [parse_variant(v) for v in args.variant]
    if not (args.model / "images.bin").is_file() and not (args.model / "images.txt").is_file():
        raise SystemExit(f"error: {args.model} is not a COLMAP model folder")
    if not (args.sequence / "gt.json").is_file():
        raise SystemExit(f"error: {args.sequence} has no gt.json (a folder of affineformer eval sfm's cache)")
    gt_doc = json.loads((args.sequence / "gt.json").read_text())
    gt = {n: np.array(T) for n, T in zip(gt_doc["names"], gt_doc["T_cw"], strict=True)}
    matcher = Matcher()
    max_error = MAX_ERROR if args.max_error is None else args.max_error
    results = []
    print(f"{args.model} ({len(gt)} frames), max error {max_error:g} px, precision {matcher.precision}")
    adjust = refine.bundle_adjust
    adjustments: list[tuple[int, float]] = []

    def recorded(rec, options, gauge="two-cameras"):  # the real adjustment, its iterations and seconds
        t0 = time.perf_counter()
        summary = adjust(rec, options, gauge)
        ceres = summary.ceres_summary
        adjustments.append((ceres.num_successful_steps + ceres.num_unsuccessful_steps,
                            time.perf_counter() - t0))
        return summary

    refine.bundle_adjust = recorded
    for name, kwargs in variants:
        kwargs = {"tolerance": BA_TOLERANCE, **kwargs}
        adjustments.clear()
        rec = pycolmap.Reconstruction(str(args.model))
        profiler = cProfile.Profile() if args.profile else None
        t = time.perf_counter()
        if profiler:
            profiler.enable()
        stats = refine.refine_reconstruction(rec, matcher, args.sequence / "frames", rounds=1,
                                             max_error=max_error, extend=True, **kwargs)
        seconds = time.perf_counter() - t
        if profiler:
            profiler.disable()
            pstats.Stats(profiler).sort_stats("tottime").print_stats(25)
        poses, info = reconstruction_poses(rec)
        row = {"variant": name, **kwargs, "seconds": seconds, "added": stats.added,
               "adjustments": [{"iterations": n, "seconds": t} for n, t in adjustments],
               **summarize(pairwise_errors(gt, poses), len(poses), len(gt)), **info}
        results.append(row)
        print(f"{name:16s} AUC@5/10/20 {row['auc@5']:5.1f} / {row['auc@10']:5.1f} / {row['auc@20']:5.1f}  "
              f"med. rot. {row['median_rot']:.3f} deg  focal {info['focal']:.1f}  added {stats.added:7d}  "
              f"track {info['track_length']:.1f}  {seconds:6.0f} s", flush=True)
        print("  bundle adjustments (iterations, s): "
              + ", ".join(f"{n} {t:.1f}" for n, t in adjustments), flush=True)
    if args.output:
        args.output.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
