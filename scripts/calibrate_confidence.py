#!/usr/bin/env python3
"""Calibrate a weights file's match confidence and pick its coarse threshold on validation pairs.

    python scripts/calibrate_confidence.py [--weights PATH] [--pairs 24] [--write]

Validation pairs only (never a benchmark's test pairs): ``real --split val`` (real photographs,
COLMAP pseudo ground truth; build them with scripts/build_real_benchmark.py), and the rendered scenes
and training-photo homographies of scripts/calibrate_inference.py (stream 777).

1. **Calibration.** The shipped matcher (its prewarp, at the lowest candidate threshold, raw scores)
   matches every pair. A match is correct when its squared symmetric epipolar distance under the
   true pose is below 1e-4 (K-normalised, the tables' P@1e-4; about 4 px at these focal lengths) on
   pose pairs, or when it lies within 3 px of the true homography. An isotonic regression of
   correctness on the score (:func:`affineformer.inference.calibration.isotonic_fit`), over all
   matches of all pairs, gives the map; the report shows the expected calibration error of raw and
   mapped confidence per benchmark.
2. **Threshold.** Each candidate coarse threshold runs on the real validation pairs; the highest
   pose AUC@10 wins, within 0.5 points the higher threshold (fewer, surer matches). The rule was
   written before the run (docs/design.md "Calibrated confidence").

``--write`` stores the map (``confidence_calibration``) and the threshold (``match_threshold``) in
the file's inference defaults, keeping the others.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

VALIDATION_SEED = 777
CORRECT_EPIPOLAR = 1e-4
CORRECT_PX = 3.0


def raw_scores(matcher) -> None:
    """Make ``matcher`` return its raw scores, every match: no calibration map and no confidence floor.
    A file's ``min_confidence`` floor (0.8 on the shipped light file) is a threshold on the *calibrated*
    confidence; left on, it cut the raw scores below 0.8 out of the fit (a bug until 2026-12-25)."""
    matcher.calibration = None
    matcher.min_confidence = 0.0


def labels(pair, k0: np.ndarray, k1: np.ndarray) -> np.ndarray:
    """Bool ``(K,)``: which matches of ``pair`` are correct (module docstring)."""
    from affineformer.evaluation import metrics
    from affineformer.evaluation.benchmarks import PosePair
    from affineformer.geometry import homography_transfer_error

    if isinstance(pair, PosePair):
        e0, e1 = pair.to_eval_frame(k0, k1)
        return metrics.symmetric_epipolar_distance(e0, e1, pair.K0, pair.K1, pair.T_0to1) < CORRECT_EPIPOLAR
    return homography_transfer_error(pair.H_0to1, k0, k1) < CORRECT_PX


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="a .safetensors file (default: the shipped weights)")
    ap.add_argument("--variant", default="light")
    ap.add_argument("--pairs", type=int, default=24, help="rendered / homography validation pairs")
    ap.add_argument("--thresholds", default="0.01,0.02,0.05,0.1,0.2")
    ap.add_argument("--cache-dir", default=str(Path("~/.cache/affineformer/validation").expanduser()))
    ap.add_argument("--write", action="store_true", help="store map and threshold in the weights file")
    args = ap.parse_args(argv)

    from affineformer.errors import UserError
    from affineformer.evaluation.benchmarks import validation_benchmarks
    from affineformer.evaluation.runner import EvalConfig, evaluate
    from affineformer.inference import calibration
    from affineformer.methods import build_method
    from affineformer.weights import default_weights_path, read_inference_defaults, set_inference_defaults

    try:
        path = Path(args.weights) if args.weights else default_weights_path(args.variant)
        thresholds = sorted(float(t) for t in args.thresholds.split(","))
        benches = validation_benchmarks(args.pairs, args.pairs, cache_dir=args.cache_dir)
        method = build_method(
            "affineformer", variant=args.variant, weights=str(path), threshold=thresholds[0]
        )
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    raw_scores(method.matcher)

    scores, correct, per_bench = [], [], {}
    for name, bench in benches.items():
        s_b, c_b = [], []
        for pair in bench:
            if not pair.info.get("overlap", True):
                continue
            k0, k1, sc = method.match(pair.image0, pair.image1)
            s_b.append(np.asarray(sc, np.float64))
            c_b.append(labels(pair, np.asarray(k0, np.float64), np.asarray(k1, np.float64)))
        per_bench[name] = (np.concatenate(s_b), np.concatenate(c_b))
        scores.append(per_bench[name][0])
        correct.append(per_bench[name][1])
        print(
            f"{name}: {len(s_b)} pairs, {len(per_bench[name][0])} matches, "
            f"{100 * per_bench[name][1].mean():.1f} % correct",
            flush=True,
        )
    x, y = calibration.isotonic_fit(np.concatenate(scores), np.concatenate(correct))
    knots = calibration.thin_knots(x, y)
    print("calibration knots (score -> share correct):")
    print("  " + ", ".join(f"{a:.3f}->{b:.2f}" for a, b in zip(*knots, strict=True)))
    for name, (s, c) in per_bench.items():
        raw = calibration.expected_calibration_error(s, c)
        cal = calibration.expected_calibration_error(calibration.apply(knots, s), c)
        print(f"  {name:22s} ECE raw {raw:.3f} -> calibrated {cal:.3f}")

    rows = {}
    for t in thresholds:
        m = build_method("affineformer", variant=args.variant, weights=str(path), threshold=t)
        m.matcher.calibration = knots  # the matcher as it will ship: the new map under the file's floor
        m.name = f"threshold={t:g}"
        r = evaluate(benches["real-val"], [m], EvalConfig(), progress=False)["methods"][m.name]
        rows[t] = r
        print(
            f"real-val threshold {t:<6g} AUC@5/10/20 {r['auc@5']:5.1f} {r['auc@10']:5.1f} {r['auc@20']:5.1f} "
            f"P@1e-4 {r['precision@0.0001']:5.1f} matches {r['num_matches']:6.0f}",
            flush=True,
        )
    best = max(r["auc@10"] for r in rows.values())
    chosen = max(t for t, r in rows.items() if r["auc@10"] >= best - 0.5)
    print(
        f"chosen: match_threshold={chosen:g} (real-val AUC@10 {rows[chosen]['auc@10']:.1f}, best {best:.1f})"
    )
    if args.write:
        inference = read_inference_defaults(path)
        inference["match_threshold"] = chosen
        inference["confidence_calibration"] = [[round(float(v), 5) for v in k] for k in knots]
        set_inference_defaults(path, inference)
        print(f"wrote match_threshold and confidence_calibration into {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
