#!/usr/bin/env python3
"""Decide whether the rotation or the scale search (issue 20) becomes a shipped default, on the
validation pairs only, under the rule of docs/design.md "Rotation and scale search as defaults".

    python scripts/validate_search.py [--pose-pairs 24] [--homography-pairs 24] [--output runs/search.json]

The shipped matcher runs as it is, with ``rotation="search"`` and with ``scale="search"`` (one
process, the same pairs); one line per validation set and mode, seconds per pair included, then one
verdict line per search: it becomes a default only if it loses at most 0.5 of the main AUC (pose
AUC@10, homography AUC@3px) on every validation set and gains at least 1.0 on one.
"""

from __future__ import annotations

import argparse
import json
import sys

from affineformer.errors import UserError

MAIN = {"real-val": "auc@10", "rendered-777": "auc@10", "photo-homography-777": "auc@3px"}


class Named:
    """A method under another name (the runner keys results by ``name``)."""

    def __init__(self, method, name: str) -> None:
        self.method, self.name = method, name

    def match(self, image0, image1):
        return self.method.match(image0, image1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pose-pairs", type=int, default=24)
    ap.add_argument("--homography-pairs", type=int, default=24)
    ap.add_argument("--output", default=None)
    args = ap.parse_args(argv)
    from affineformer.evaluation.benchmarks import evaluate_validation, validation_benchmarks
    from affineformer.methods.affineformer import AffineFormerMatcher

    try:
        benches = validation_benchmarks(args.pose_pairs, args.homography_pairs)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    methods = [
        Named(AffineFormerMatcher(), "shipped"),
        Named(AffineFormerMatcher(rotation="search"), "rotation-search"),
        Named(AffineFormerMatcher(scale="search"), "scale-search"),
    ]
    results = evaluate_validation(benches, methods, seconds=True)
    for mode in ("rotation-search", "scale-search"):
        diffs = {b: results[mode][b][k] - results["shipped"][b][k] for b, k in MAIN.items()}
        ok = all(d >= -0.5 for d in diffs.values()) and any(d >= 1.0 for d in diffs.values())
        text = ", ".join(f"{b} {d:+.1f}" for b, d in diffs.items())
        print(f"{mode}: {text}: {'becomes the default' if ok else 'stays off'}")
    if args.output:
        with open(args.output, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
