"""Pick a weights file's inference defaults (coarse match threshold, refinement passes, prewarp) on
validation pairs.

    python scripts/calibrate_inference.py [--weights PATH] [--pairs 24] [--pose-pairs N] [--write]

Validation data, never the benchmarks' pairs or the held-out photos: photo homographies of the
*training* photos (``$AFFINEFORMER_PHOTOS/train-permissive.txt``) and rendered synthetic scenes, both
from scene stream 777 (the synthetic benchmarks use 150001 / 150002). Every combination of
``--thresholds`` x ``--iterations`` runs through ``affineformer.evaluation`` (OpenCV RANSAC), then
each ``--prewarp`` mode at the chosen threshold and pass count (the only cell where a mode is judged);
the score is the mean of the two bar metrics of docs/weights.md, homography AUC@5px and pose
AUC@10.

- Threshold and passes: among the rows without prewarp ("none"), within 0.5 points of the best, the
  highest threshold and the fewest passes win.
- Prewarp: at that threshold and pass count, a mode replaces "none" only if its score is at least 1
  point higher, its homography AUC@10px is not lower and its pose AUC@10 is at most 2 points lower
  (the pose half over a few dozen rendered pairs is noisy). Among such modes the highest score wins;
  within 0.5 points, the earlier (simpler) one of affineformer.inference.PREWARP_MODES.

``--write`` stores the choice in the file's metadata (key "inference"), which ``build_model`` then
applies by default.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

VALIDATION_SEED = 777


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=None, help="a .safetensors file (default: the shipped weights)")
    ap.add_argument("--variant", default="light")
    ap.add_argument("--pairs", type=int, default=24, help="validation pairs per benchmark")
    ap.add_argument("--pose-pairs", type=int, default=None, help="rendered pose pairs (default: --pairs)")
    ap.add_argument("--thresholds", default="0.01,0.02,0.05,0.1,0.2")
    ap.add_argument("--iterations", default="1,2,3")
    ap.add_argument("--prewarp", default="none",
                    help="comma-separated modes of affineformer.inference.PREWARP_MODES")
    ap.add_argument("--cache-dir", default=str(Path("~/.cache/affineformer/validation").expanduser()),
                    help="where rendered validation scenes are kept between runs")
    ap.add_argument("--write", action="store_true", help="store the choice in the weights file")
    args = ap.parse_args(argv)

    import torch

    from affineformer.errors import UserError
    from affineformer.evaluation.runner import EvalConfig, evaluate
    from affineformer.evaluation.synthetic import SyntheticHomography, SyntheticPose
    from affineformer.inference import PREWARP_MODES as MODES
    from affineformer.inference.prewarp import rematch
    from affineformer.methods.base import as_result, to_tensor
    from affineformer.model import model_config
    from affineformer.weights import build_model, default_weights_path, set_inference_defaults

    class Features:
        """The network's features of the pair being evaluated, computed once for all combinations
        (``evaluate`` hands every method the same image arrays of a pair in turn)."""

        def __init__(self, model):
            self.model, self.key, self.feats, self.batch = model, None, None, None

        def __call__(self, image0, image1):
            if self.key != (id(image0), id(image1)):
                self.batch = {"image0": to_tensor(image0), "image1": to_tensor(image1)}
                self.key = (id(image0), id(image1))
                self.feats = self.model.extract(self.batch, keep_sim=False)
            return self.feats

    class Combination:
        def __init__(self, features, threshold, passes, prewarp):
            self.features, self.t, self.n, self.prewarp = features, threshold, passes, prewarp
            self.name = f"thr={threshold:g} passes={passes}" + ("" if prewarp == "none" else f" {prewarp}")

        def match(self, image0, image1):
            model = self.features.model
            with torch.inference_mode():
                feats = self.features(image0, image1)
                model.config = model.config.replace(match_threshold=self.t, fine_iterations=self.n)
                first = model.match_features(feats)
                batch = self.features.batch
                out = rematch(model, batch["image0"], batch["image1"], first, self.prewarp) or first
            return as_result(out["keypoints0"], out["keypoints1"], out["confidence"])

    try:
        path = Path(args.weights) if args.weights else default_weights_path(args.variant)
        photos = Path(os.environ.get("AFFINEFORMER_PHOTOS", "~/.cache/affineformer/photos")).expanduser()
        train_list = photos / "train-permissive.txt"
        if not train_list.is_file():
            raise UserError(f"{train_list} not found: run python scripts/fetch_training_photos.py first")
        try:
            thresholds = [float(t) for t in args.thresholds.split(",")]
            passes = [int(n) for n in args.iterations.split(",")]
        except ValueError:
            raise UserError("--thresholds takes numbers and --iterations integers, comma-separated") from None
        modes = args.prewarp.split(",")
        if "none" not in modes:
            raise UserError("--prewarp must include none (the reference every mode is judged against)")
        unknown = sorted(set(modes) - set(MODES))
        if unknown:
            raise UserError(f"unknown --prewarp mode(s) {', '.join(unknown)}; choose from {', '.join(MODES)}")
        for t in thresholds:  # one-line error if invalid
            for n in passes:
                model_config(args.variant, match_threshold=t, fine_iterations=n)
        pose_pairs = args.pairs if args.pose_pairs is None else args.pose_pairs
        # the network alone: the file's prewarp default (a matcher-layer setting) is not applied, every
        # row names its mode
        features = Features(build_model(args.variant, weights=str(path)))
        benches = {
            "homography": SyntheticHomography(
                seed=VALIDATION_SEED, data_root=train_list, max_pairs=args.pairs
            ),
            "pose": SyntheticPose(seed=VALIDATION_SEED, max_pairs=pose_pairs, cache_dir=args.cache_dir),
        }
        rows: dict = {}

        def run(combos: list[tuple[float, int, str]]) -> None:
            methods = [Combination(features, t, n, p) for t, n, p in combos]
            results = {
                k: evaluate(b, methods, EvalConfig(), progress=False)["methods"] for k, b in benches.items()
            }
            for c, m in zip(combos, methods, strict=True):
                hom, pose = results["homography"][m.name], results["pose"][m.name]
                score = (hom["auc@5px"] + pose["auc@10"]) / 2
                rows[c] = (score, hom, pose)
                print(f"{m.name:34s} homography AUC@5px {hom['auc@5px']:5.1f} "
                      f"AUC@10px {hom['auc@10px']:5.1f} correct@3px {hom['correct@3px']:6.0f} "
                      f"pose AUC@10 {pose['auc@10']:5.1f} matches {pose['num_matches']:6.0f} "
                      f"-> score {score:5.1f}", flush=True)

        # the prewarp modes are only judged at the cell chosen without prewarp: run them there only
        run([(t, n, "none") for t in thresholds for n in passes])
        t, n = choose_cell(rows)
        run([(t, n, p) for p in modes if p != "none"])
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t, n, p, score, best = choose(rows, MODES)
    print(f"chosen: match_threshold={t:g} fine_iterations={n} prewarp={p} (score {score:.1f}, best without "
          f"prewarp {best:.1f}; {len(benches['homography'])} homography / {len(benches['pose'])} pose pairs)")
    if args.write:
        set_inference_defaults(path, {"match_threshold": t, "fine_iterations": n, "prewarp": p})
        print(f"wrote the inference defaults into {path}")
    return 0


def choose_cell(rows: dict) -> tuple[float, int]:
    """Threshold and passes among the rows without prewarp: within 0.5 points of the best score, the
    highest threshold, then the fewest passes (``rows`` as in :func:`choose`)."""
    plain = {(t, n): r[0] for (t, n, p), r in rows.items() if p == "none"}
    best = max(plain.values())
    return max((k for k, v in plain.items() if v >= best - 0.5), key=lambda k: (k[0], -k[1]))


def choose(rows: dict, modes: tuple[str, ...]) -> tuple[float, int, str, float, float]:
    """The rule of the module docstring. ``rows``: ``(threshold, passes, prewarp) -> (score, homography
    metrics, pose metrics)``; returns threshold, passes, prewarp, its score and the best score without
    prewarp."""
    t, n = choose_cell(rows)
    best = max(r[0] for (_, _, p), r in rows.items() if p == "none")
    ref_score, ref_hom, ref_pose = rows[t, n, "none"]
    passing = [
        (score, p)
        for (tt, nn, p), (score, hom, pose) in rows.items()
        if (tt, nn) == (t, n) and p != "none" and score >= ref_score + 1.0
        and hom["auc@10px"] >= ref_hom["auc@10px"] and pose["auc@10"] >= ref_pose["auc@10"] - 2.0
    ]
    if not passing:
        return t, n, "none", ref_score, best
    top = max(s for s, _ in passing)
    score, p = min((r for r in passing if r[0] >= top - 0.5), key=lambda r: modes.index(r[1]))
    return t, n, p, score, best


if __name__ == "__main__":
    sys.exit(main())
