#!/usr/bin/env python3
"""Whether the prewarp's first pass may run at reduced resolution, under the rule written beforehand.

    python scripts/validate_first_pass.py [--scale 0.5] [--weights default] [--pose-pairs 48]
        [--homography-pairs 24] [--output runs/first-pass.json]

The shipped matcher (its weights' inference defaults, precision "auto") runs twice in one process,
with ``first_pass_scale`` 1 and ``--scale``, the two taking turns on every pair (the evaluation runner
gives each pair to every method in turn, so load drifts of a shared machine hit both alike), on the
validation pairs of the prewarp gate only (:func:`affineformer.evaluation.benchmarks.
validation_benchmarks`: real ``val``, rendered and training-photo homographies of stream 777). The
rule of docs/design.md "A first pass at reduced resolution" decides: the smaller first pass is
adopted if the mean time per pair over all pairs is at least ``--min-saving`` (10 %) lower and no
set loses more than 1.0 AUC point (real val AUC@10, photo-homography AUC@3px) or 2.0 points
(rendered AUC@10). Exit status 0 either way; the verdict is the last line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

#: (benchmark, metric, largest loss allowed) of the rule.
BOUNDS = (
    ("real-val", "auc@10", 1.0), ("rendered-777", "auc@10", 2.0), ("photo-homography-777", "auc@3px", 1.0)
)


def verdict(full: dict, small: dict, min_saving: float) -> tuple[bool, list[str]]:
    """Whether ``small`` (the reduced first pass) is adopted over ``full``, and one line per criterion.

    ``full`` / ``small``: per benchmark of :data:`BOUNDS` the runner's row (its metric,
    ``seconds_per_pair`` and ``num_pairs``)."""
    ok, lines = True, []
    for bench, key, slack in BOUNDS:
        diff = small[bench][key] - full[bench][key]
        passed = diff >= -slack
        ok &= passed
        lines.append(f"{bench:22s} {key:8s} {full[bench][key]:5.1f} -> {small[bench][key]:5.1f} "
                     f"({diff:+.1f}, needs >= -{slack:g}): {'pass' if passed else 'FAIL'}")

    def mean_time(rows: dict) -> float:
        n = sum(rows[b]["num_pairs"] for b, _, _ in BOUNDS)
        return sum(rows[b]["seconds_per_pair"] * rows[b]["num_pairs"] for b, _, _ in BOUNDS) / n

    t_full, t_small = mean_time(full), mean_time(small)
    saving = 1.0 - t_small / t_full
    passed = saving >= min_saving
    ok &= passed
    need = f"needs >= {100 * min_saving:g} %"
    lines.append(f"{'all pairs':22s} {'s/pair':8s} {t_full:5.3f} -> {t_small:5.3f} "
                 f"({100 * saving:+.1f} % saved, {need}): {'pass' if passed else 'FAIL'}")
    return ok, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=float, default=0.5, help="the reduced first pass's scale (default 0.5)")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--pose-pairs", type=int, default=48)
    ap.add_argument("--homography-pairs", type=int, default=24)
    ap.add_argument("--min-saving", type=float, default=0.10)
    ap.add_argument("--cache-dir", default=str(Path("~/.cache/affineformer/validation").expanduser()))
    ap.add_argument("--output", default=None, help="write both results as JSON here")
    args = ap.parse_args(argv)

    from affineformer.errors import UserError
    from affineformer.evaluation.benchmarks import evaluate_validation, validation_benchmarks
    from affineformer.methods import build_method

    try:
        benches = validation_benchmarks(args.pose_pairs, args.homography_pairs, False, args.cache_dir)
        methods = []
        for label, scale in (("full", 1.0), ("small", args.scale)):
            m = build_method("affineformer", weights=args.weights, first_pass_scale=scale)
            m.name = label
            methods.append(m)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    first = methods[0].matcher
    print(f"weights {args.weights}, prewarp {first.prewarp}, precision {first.precision}, "
          f"first pass at 1 vs {args.scale:g}", flush=True)
    results = evaluate_validation(benches, methods, seconds=True)
    ok, lines = verdict(results["full"], results["small"], args.min_saving)
    print("\n".join(lines))
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(results, indent=1))
    adopted = "the reduced first pass becomes the default"
    print(f"verdict: {adopted if ok else 'the first pass stays at full resolution'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
