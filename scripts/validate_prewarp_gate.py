#!/usr/bin/env python3
"""Validation of the prewarp gate's constants (docs/design.md "gate by geometric verification").

    python scripts/validate_prewarp_gate.py [--benchmarks real-val,synthetic-pose-777,photo-homography-777]
        [--candidates 32:0.5,64:0.5,32:0.7,64:0.7]

Each candidate ``GATE_PX:MIN_EXPLAINED`` runs the shipped network (bf16) with a homography prewarp
beside the single pass ("none") on validation pairs only: ``real --split val`` and stream 777 of
scripts/calibrate_inference.py. The first pass is computed once per pair and shared. Rows show
AUC, precision, matches and the count of each gate decision. Logs of the runs that chose the shipped
constants: docs/logs/calibration/gate-round1.txt (MIN_EXPLAINED alone, GATE_PX 8) and gate-round2.txt.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--benchmarks", default="real-val,synthetic-pose-777,photo-homography-777")
    ap.add_argument("--candidates", default="32:0.5,64:0.5,32:0.7,64:0.7")
    ap.add_argument("--precision", default="bf16")
    args = ap.parse_args(argv)

    import torch

    from affineformer.evaluation.real import RealPose
    from affineformer.evaluation.runner import EvalConfig, evaluate
    from affineformer.evaluation.synthetic import SyntheticHomography, SyntheticPose
    from affineformer.inference.prewarp import rematch
    from affineformer.methods.base import as_result, to_tensor
    from affineformer.runtime import autocast
    from affineformer.weights import build_model

    model = build_model("light", weights="default").eval().fold_batchnorm()

    class FirstPass:
        """The single pass of the pair being evaluated, computed once for every candidate."""

        key, batch, out = None, None, None

        def __call__(self, image0, image1) -> dict:
            if self.key != (id(image0), id(image1)):
                self.batch = {"image0": to_tensor(image0), "image1": to_tensor(image1)}
                self.key = (id(image0), id(image1))
                with torch.inference_mode(), autocast(args.precision, "cpu"):
                    self.out = model(self.batch, return_features=True)
            return self.out

    first_pass = FirstPass()

    class Candidate:
        def __init__(self, gate_px: float | None, min_explained: float | None) -> None:
            self.gate_px, self.min_explained, self.decisions = gate_px, min_explained, []
            self.name = (
                "none" if gate_px is None else f"homography gate={gate_px:g} explained={min_explained:g}"
            )

        def match(self, image0, image1):
            out = first_pass(image0, image1)
            first = {k: out[k] for k in ("keypoints0", "keypoints1", "confidence")}
            res = None
            if self.gate_px is not None:
                log: dict = {}
                with torch.inference_mode(), autocast(args.precision, "cpu"):
                    res = rematch(
                        model,
                        first_pass.batch["image0"],
                        first_pass.batch["image1"],
                        first,
                        "homography",
                        features=(out["features0"], out["features1"]),
                        log=log,
                        min_explained=self.min_explained,
                        gate_px=self.gate_px,
                    )
                self.decisions.append(log.get("decision"))
            o = res or first
            return as_result(o["keypoints0"], o["keypoints1"], o["confidence"])

    combos = [(None, None)] + [tuple(float(v) for v in c.split(":")) for c in args.candidates.split(",")]
    methods = [Candidate(g, e) for g, e in combos]
    cache = str(Path("~/.cache/affineformer/validation").expanduser())
    photos = Path("~/.cache/affineformer/photos/train-permissive.txt").expanduser()
    benches = {
        "real-val": lambda: RealPose(split="val", nonoverlap=False),
        "synthetic-pose-777": lambda: SyntheticPose(seed=777, max_pairs=24, cache_dir=cache),
        "photo-homography-777": lambda: SyntheticHomography(seed=777, data_root=photos, max_pairs=24),
    }
    for name in args.benchmarks.split(","):
        bench, t0 = benches[name](), time.time()
        res = evaluate(bench, methods, EvalConfig(), progress=False)
        keys = (
            ("auc@5", "auc@10", "auc@20", "precision@0.0005")
            if bench.task == "pose"
            else ("auc@1px", "auc@3px", "auc@5px", "auc@10px", "precision@3px")
        )
        for m in methods:
            r = res["methods"][m.name]
            row = " ".join(f"{k} {r[k]:5.1f}" for k in keys)
            print(f"{name} {m.name:40s} {row} matches {r['num_matches']:6.0f} {dict(Counter(m.decisions))}")
            m.decisions = []
        print(f"{name} seconds {time.time() - t0:.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
