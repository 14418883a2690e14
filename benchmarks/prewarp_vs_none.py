"""The shipped prewarp mode against ``--prewarp none`` on every benchmark of the project, one run.

    python benchmarks/prewarp_vs_none.py [--max-pairs 24] [--output runs/prewarp-vs-none.json]
        [--weights FILE]

Both rows are the shipped matcher (weights, threshold, calibration, precision "auto"); only the
prewarp differs. Benchmarks: ``real`` (val and test; build them with scripts/build_real_benchmark.py),
synthetic pose, synthetic homography and the held-out photos (homography; needs
scripts/fetch_training_photos.py), ``--max-pairs`` evenly spread pairs each for the synthetic ones.
The table gives pose AUC@5/10/20 or homography AUC@1/3/5/10 px, the precision and the difference
(shipped minus none) of the main metric (pose AUC@10, homography AUC@3px).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-pairs", type=int, default=24)
    ap.add_argument("--output", default=None, help="write all results as JSON here")
    ap.add_argument("--weights", default="default",
                    help="a weights file with its inference defaults (default: the shipped one)")
    args = ap.parse_args(argv)

    from affineformer.evaluation.benchmarks import build_benchmark
    from affineformer.evaluation.runner import EvalConfig, evaluate
    from affineformer.methods import build_method

    photos = Path("~/.cache/affineformer/photos/heldout.txt").expanduser()
    specs = [
        ("real-val", "pose", "real", None, None, "val"),
        ("real-test", "pose", "real", None, None, "test"),
        ("synthetic-pose", "pose", "synthetic", None, args.max_pairs, "test"),
        ("synthetic-homography", "homography", "synthetic", None, args.max_pairs, "test"),
        ("held-out-photos", "homography", "synthetic", photos, args.max_pairs, "test"),
    ]
    shipped = build_method("affineformer", weights=args.weights)
    shipped.name = f"shipped ({shipped.matcher.prewarp})"
    single = build_method("affineformer", weights=args.weights, prewarp="none")
    single.name = "none"
    results, lines = {}, []
    for label, task, name, root, max_pairs, split in specs:
        bench = build_benchmark(task, name, root, max_pairs, split=split)
        r = evaluate(bench, [shipped, single], EvalConfig(top_k=None), progress=False)
        results[label] = {
            k: {m: v for m, v in r["methods"][k].items() if "per_pair" not in m} for k in r["methods"]
        }
        keys = (
            ("auc@5", "auc@10", "auc@20", "precision@0.0001")
            if task == "pose"
            else ("auc@1px", "auc@3px", "auc@5px", "auc@10px", "precision@3px")
        )
        main_key = "auc@10" if task == "pose" else "auc@3px"
        a, b = r["methods"][shipped.name], r["methods"][single.name]
        for m in (a, b):
            row = " ".join(f"{k} {m[k]:5.1f}" for k in keys)
            who = shipped.name if m is a else single.name
            lines.append(f"{label:22s} {who:20s} {row} matches {m['num_matches']:6.0f}")
        lines.append(f"{label:22s} {'difference':20s} {main_key} {a[main_key] - b[main_key]:+.1f}")
        print("\n".join(lines[-3:]), flush=True)
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
