#!/usr/bin/env python3
"""Validation of the matcher's pair-level overlap check, ``min_verified`` (docs/design.md "Pairs that
do not overlap").

    python scripts/validate_nonoverlap.py [--candidates 20,40,80,160] [--pose-pairs 24]
        [--variant full] [--weights FILE]

The shipped matcher (its defaults, the check off) matches validation pairs only: ``real --split val``
(with its pairs of different scenes), the rendered and photo-homography pairs of stream 777
(scripts/calibrate_inference.py) and 24 pairs of two different training photos (stream 777, longest
side 640). For each pair it records the matches and their fundamental-matrix inliers (1 px). For each
candidate it then reports the overlapping pairs rejected, their cost (the AUC, pose @10 or homography
@3 px, minus the AUC with the rejected pairs counted as failed) and the mean matches left on pairs
that do not overlap.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--candidates", default="20,40,80,160")
    ap.add_argument("--pose-pairs", type=int, default=24, help="rendered validation pairs (stream 777)")
    ap.add_argument("--variant", choices=("light", "full"), default=None,
                    help="the shipped file of this variant (default: --weights' own, else light)")
    ap.add_argument("--weights", default="default", help="weights file (default: shipped)")
    args = ap.parse_args(argv)

    from affineformer.data.common import read_gray, resize_image, resized_size
    from affineformer.evaluation import metrics
    from affineformer.evaluation.benchmarks import TRAINING_PHOTOS, VALIDATION_SEED, validation_benchmarks
    from affineformer.evaluation.runner import EvalConfig, MethodRecord, evaluate_pair
    from affineformer.inference.prewarp import verified_inliers
    from affineformer.methods import build_method

    candidates = [int(c) for c in args.candidates.split(",")]
    method = build_method("affineformer", variant=args.variant, weights=args.weights, min_verified=0)
    print(f"{method.variant} matcher, weights {args.weights}, its defaults with the check off", flush=True)

    class Recorder:
        """The shipped matcher, recording each pair's fundamental-matrix inliers."""

        name = "affineformer"

        def __init__(self) -> None:
            self.verified: list[int] = []

        def match(self, image0, image1):
            k0, k1, sc = method.match(image0, image1)
            self.verified.append(int(verified_inliers(np.asarray(k0, float), np.asarray(k1, float)).sum()))
            return k0, k1, sc

    benches = validation_benchmarks(pose_pairs=args.pose_pairs)
    for name, bench in benches.items():
        rec, m = MethodRecord("affineformer"), Recorder()
        overlap_verified, other = [], []
        for pair in bench:
            n_pose = len(rec.errors)
            evaluate_pair(m, pair, EvalConfig(), rec)
            if len(rec.errors) > n_pose:
                overlap_verified.append(m.verified[-1])
            else:
                other.append((rec.nonoverlap[-1][1], m.verified[-1]))
        errs = np.asarray(rec.errors)
        th, key = (
            (metrics.POSE_THRESHOLDS, 10) if bench.task == "pose" else (metrics.HOMOGRAPHY_THRESHOLDS, 3)
        )
        base = 100 * metrics.error_auc(errs, th)[key]
        for v in candidates:
            rejected = np.asarray(overlap_verified) < v
            auc = 100 * metrics.error_auc(np.where(rejected, np.inf, errs), th)[key]
            line = (
                f"min_verified={v:<4d} {name:22s} rejected {int(rejected.sum())}/{len(errs)}, "
                f"AUC@{key} {base:.1f} -> {auc:.1f}"
            )
            if other:
                left = np.mean([n if k >= v else 0 for n, k in other])
                off = np.mean([n for n, _ in other])
                line += f"; {len(other)} pairs of different scenes: {left:.0f} matches (check off {off:.0f})"
            print(line, flush=True)
    photos = TRAINING_PHOTOS
    files = [line.strip() for line in photos.read_text().splitlines() if line.strip()]
    rng = np.random.default_rng(VALIDATION_SEED)
    other = []
    for _ in range(24):
        images = []
        for i in rng.choice(len(files), 2, replace=False):
            img = read_gray(photos.parent / files[i])
            images.append(resize_image(img, resized_size(img.shape[1], img.shape[0], 640, 8)))
        k0, k1, _ = method.match(*images)
        other.append((len(k0), int(verified_inliers(np.asarray(k0, float), np.asarray(k1, float)).sum())))
    for v in candidates:
        left = np.mean([n if k >= v else 0 for n, k in other])
        print(
            f"min_verified={v:<4d} {'photo-nonoverlap-777':22s} 24 pairs of different photos: "
            f"{left:.0f} matches (check off {np.mean([n for n, _ in other]):.0f})",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
