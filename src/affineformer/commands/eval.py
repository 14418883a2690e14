"""``affineformer eval pose|homography``: the paper's evaluation protocols on several matchers."""

from __future__ import annotations

import argparse

from ..inference import PREWARP_MODES
from .match import add_precision_argument

POSE_EPILOG = """\
Every method goes through the same pairs, resizing and estimator; the table shows pose AUC@5/10/20
(percent), epipolar precision at 5e-4 and 1e-4 (percent), mean matches, failed pairs and seconds per
pair. --output DIR writes results.json (per-method metrics and per-pair errors; failed pairs have a
null error) and error_recall.png.

Benchmarks:
  real            real photographs, COLMAP pseudo ground truth, split by scene (--split val|test|all);
                  also pairs of different scenes (#m/no-ovl: mean matches returned there). Build
                  once: python scripts/build_real_benchmark.py (cache: --data-root)
  synthetic       rendered 3D scenes with exact pose (offline, fixed seed, held-out textures,
                  graded viewpoint change); 300 pairs, --max-pairs defaults to 24
  synthetic-plaza the same with the held-back scene family "plaza" (buildings around a square,
                  sky, up to 60 deg of viewpoint change, relighting) that training never renders
  megadepth-1500  --data-root: MegaDepth test images; scene infos in DATA_ROOT/scene_info or --pairs
  scannet-1500    --data-root: folder of scene*/ with test.npz and intrinsics.npz (or --pairs)

Examples:
  affineformer eval pose --benchmark synthetic --methods sift,orb,affineformer --weights none
  affineformer eval pose --benchmark synthetic-plaza --methods affineformer,sift,disk+lightglue
  affineformer eval pose --benchmark megadepth-1500 --data-root data/megadepth/test \\
      --methods affineformer --variant full --output runs/md1500
  affineformer eval pose --benchmark scannet-1500 --data-root data/scannet/test --estimator poselib
"""

HOMOGRAPHY_EPILOG = """\
Homography by RANSAC (OpenCV findHomography, threshold 3 px, or PoseLib), mean error of the four
image corners (corner pixel centres (0,0), (W-1,0), (W-1,H-1), (0,H-1)); the table shows the AUC at
1/3/5/10 px (percent). HPatches: short side 480, 8 large sequences dropped, top 1000 matches by score.

Benchmarks:
  synthetic   graded random homographies of held-out texture collages (offline, fixed seed), or of
              the photos in --data-root when given; 300 pairs, --max-pairs defaults to 24
  synthetic-rotated  the same with any rotation (uniform over 360 deg), its own seed; AffineFormer
              handles it with --rotation search
  synthetic-zoom  close/far pairs (x3-x4 zoom in or out), its own seed; AffineFormer handles it with
              --scale search
  hpatches    --data-root: folder of the sequences <seq>/1.ppm..6.ppm, H_1_2..H_1_6

Examples:
  affineformer eval homography --benchmark synthetic --methods sift,orb,xfeat
  affineformer eval homography --benchmark hpatches --data-root data/hpatches-sequences-release \\
      --methods affineformer,sift --output runs/hpatches
"""


def _add_common(p: argparse.ArgumentParser, benchmarks: tuple[str, ...]) -> None:
    p.add_argument("--benchmark", required=True, choices=benchmarks)
    p.add_argument("--data-root", default=None, help="dataset folder (see the benchmarks above)")
    p.add_argument(
        "--pairs", default=None, help="pair list: scene-info .npz/folder (MegaDepth), test.npz (ScanNet)"
    )
    p.add_argument(
        "--methods",
        default="affineformer,sift",
        help="comma-separated: affineformer (--variant / --weights), affineformer-light and "
        "affineformer-full (the shipped files, each with its own defaults), sift, sift-mnn, orb, xfeat, "
        "disk+lightglue, aliked+lightglue, loftr (default: %(default)s)",
    )
    p.add_argument(
        "--variant", choices=("light", "full"), default=None,
        help="model size (default: the --weights file's own variant, else light)",
    )
    p.add_argument(
        "--weights",
        default="default",
        help="AffineFormer weights: 'default' (shipped), 'none' (random), or a checkpoint path",
    )
    p.add_argument(
        "--prewarp",
        choices=PREWARP_MODES,
        help="AffineFormer two-pass mode (default: the weights' validated value; "
        "'none' = the paper's single pass)",
    )
    p.add_argument(
        "--rotation", choices=("none", "search"), default="none",
        help="AffineFormer: also try image 1 turned by 90/180/270 degrees (default none)",
    )
    p.add_argument(
        "--scale", choices=("none", "search"), default="none",
        help="AffineFormer: also try either image reduced to 1/2 and 0.3 (default none)",
    )
    add_precision_argument(p)
    p.add_argument(
        "--threshold", type=float, default=None,
        help="AffineFormer coarse match threshold (default: the weights' validated value)",
    )
    p.add_argument(
        "--min-confidence", type=float, default=None,
        help="AffineFormer: keep matches of at least this (calibrated) confidence (default: the "
        "weights' validated value, 0 without one)",
    )
    p.add_argument(
        "--min-verified", type=int, default=None,
        help="AffineFormer: no matches for a pair with fewer fundamental-matrix inliers "
        "(default: the weights' validated value; 0 = off)",
    )
    p.add_argument("--loftr-weights", default=None, help="kornia LoFTR checkpoint (enables method 'loftr')")
    p.add_argument("--max-keypoints", type=int, default=None, help="keypoint budget of the sparse methods")
    p.add_argument(
        "--max-pairs",
        type=int,
        default=None,
        help="evaluate this many pairs, evenly spread over the list (synthetic default: 24)",
    )
    p.add_argument(
        "--estimator", default="opencv", choices=("opencv", "poselib"), help="RANSAC implementation"
    )
    p.add_argument("--top-k", type=int, default=None, help="keep the best K matches by score before RANSAC")
    p.add_argument(
        "--device", default=None, help="torch device of the learned methods (default: cuda if available)"
    )
    p.add_argument("--output", default=None, help="folder for results.json and error_recall.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


SFM_FAMILIES_DEFAULT = ("room", "clutter", "street", "plaza")
SFM_SEED = 150_004  # affineformer.evaluation.sfm.SFM_SEED, not imported at parser time (tests check)
SFM_EPILOG = """\
Sequences: one per scene family (affineformer.data.scene_families; plaza is the held-back family,
the textures are the held-out half), rendered once into --cache-dir. Each method reconstructs each
sequence with the same pairs (--pairs) and one shared SIMPLE_RADIAL camera: affineformer runs
`affineformer reconstruct --camera-mode single` with its defaults, colmap-sift pycolmap's SIFT
extraction, matching of the same pairs and incremental mapping. A pair with an unregistered image
counts as failed (error inf).

Example:
  affineformer eval sfm --frames 40 --pairs sequential:5 --output runs/sfm
"""


def print_sfm_table(results: dict, title: str) -> None:
    """The table of an sfm benchmark result (a row per sequence and method, then the overall rows)
    and the seconds per stage of each method."""
    methods = list(results["methods"])
    sequences = list(results["methods"][methods[0]]["sequences"]) if methods else []
    keys = ("auc@5", "auc@10", "auc@20", "median_rot", "median_trans", "registered", "points",
            "reprojection_error", "seconds")
    header = f"{'sequence':10s} {'method':22s} " + " ".join(f"{k[:10]:>10s}" for k in keys)
    print(title)
    print(header + "\n" + "-" * len(header))
    for seq in [*sequences, "overall"]:
        for m in methods:
            r = results["methods"][m]["overall" if seq == "overall" else "sequences"]
            row = r if seq == "overall" else r[seq]
            cells = []
            for k in keys:
                v = row.get(k, float("nan"))
                if k == "registered":
                    cells.append(f"{row['registered']}/{row['images']}")
                else:
                    cells.append(f"{v:.2f}" if k in ("reprojection_error",) else f"{v:.1f}")
            print(f"{seq:10s} {m:22s} " + " ".join(f"{c:>10s}" for c in cells))
    for m in methods:
        stages = {k[len("seconds_"):]: v for k, v in results["methods"][m]["overall"].items()
                  if k.startswith("seconds_")}
        if stages:
            listed = ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
            print(f"seconds per stage, all sequences, {m}: {listed}")


def _write_results(results: dict, output: str | None) -> None:
    import json
    from pathlib import Path

    from ..io import atomic_output

    if output:
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_output(out / "results.json") as tmp:
            Path(tmp).write_text(json.dumps(results, indent=1, default=float))
        print(f"wrote {out / 'results.json'}")


def pool_sfm(args: argparse.Namespace) -> int:
    """``eval sfm --pool DIR,...``: the results.json of runs on disjoint sequences as one result."""
    import json
    from pathlib import Path

    from ..errors import UserError
    from ..evaluation.sfm import pool_results

    dirs = [d.strip() for d in args.pool.split(",") if d.strip()]
    runs = []
    for d in dirs:
        f = Path(d) / "results.json"
        try:
            runs.append(json.loads(f.read_text()))
        except FileNotFoundError:
            raise UserError(f"--pool: {f} does not exist") from None
        except (OSError, ValueError) as exc:
            raise UserError(f"--pool: {f} is not a readable results.json ({exc})") from None
    results = pool_results(runs, dirs)
    n = len(next(iter(results["methods"].values()))["sequences"]) if results["methods"] else 0
    print_sfm_table(results, f"sfm, stream {results['seed']}, pairs {results['pairs']}: {n} sequences pooled "
                             f"from {', '.join(dirs)}")
    _write_results(results, args.output)
    return 0


def run_sfm(args: argparse.Namespace) -> int:
    import shlex
    import tempfile
    from pathlib import Path

    from ..errors import UserError
    from ..evaluation.sfm import SFM_METHODS, evaluate_sfm, render_sequence

    if args.pool:
        return pool_sfm(args)
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = [m for m in methods if m not in SFM_METHODS]
    if not methods or unknown:
        raise UserError(f"--methods: choose from {', '.join(SFM_METHODS)}")
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise UserError(f"--size must be WxH, got {args.size!r}") from None
    if w < 64 or h < 64:
        raise UserError(f"--size must be at least 64x64, got {args.size}")
    from ..evaluation.sfm import sequential_overlap

    sequential_overlap(args.pairs)
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    if args.seed < 0:
        raise UserError(f"--seed must be at least 0, got {args.seed}")
    try:
        extra = shlex.split(args.reconstruct_args)
    except ValueError as exc:
        raise UserError(f"--reconstruct-args: {exc}") from None
    sequences = [render_sequence(f, args.cache_dir, seed=args.seed, n_frames=args.frames, size=(w, h))
                 for f in families]
    work = args.work_dir or (str(Path(args.output) / "work") if args.output else tempfile.mkdtemp())
    results = evaluate_sfm(sequences, methods, work, args.pairs, extra_args=extra)
    results["seed"] = args.seed
    print_sfm_table(results, f"sfm ({args.benchmark}, stream {args.seed}), {len(sequences)} sequences of "
                             f"{args.frames} frames at {w}x{h}, pairs {args.pairs}"
                             + (f", reconstruct {args.reconstruct_args}" if extra else ""))
    _write_results(results, args.output)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate matchers on pose or homography benchmarks",
        description="Evaluate matchers with the LoFTR-family protocols.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'affineformer eval pose --help' or 'affineformer eval homography --help'.",
    )
    sub = p.add_subparsers(dest="eval_task", metavar="TASK", required=True)
    pose = sub.add_parser(
        "pose",
        help="relative pose AUC@5/10/20 (essential matrix)",
        description="Relative pose evaluation.",
        epilog=POSE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_common(pose, ("real", "synthetic", "synthetic-plaza", "megadepth-1500", "scannet-1500"))
    pose.add_argument(
        "--split", default="test", choices=("val", "test", "all"), help="real: scenes to use (default: test)"
    )
    pose.add_argument("--cache-dir", default=None, help="synthetic: keep rendered pairs here for later runs")
    pose.set_defaults(func=run, task="pose")
    hom = sub.add_parser(
        "homography",
        help="homography corner-error AUC@1/3/5/10 px",
        description="Homography evaluation.",
        epilog=HOMOGRAPHY_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_common(hom, ("synthetic", "synthetic-rotated", "synthetic-zoom", "hpatches"))
    hom.set_defaults(func=run, task="homography", cache_dir=None, split="test")
    sfm = sub.add_parser(
        "sfm",
        help="structure from motion on rendered sequences: affineformer reconstruct vs COLMAP SIFT",
        description="SfM evaluation: rendered sequences with exact poses, reconstructed by each method "
        "with the same pairs scheme and one shared camera; pairwise relative-pose AUC over all image pairs.",
        epilog=SFM_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sfm.add_argument("--benchmark", default="synthetic", choices=("synthetic",))
    sfm.add_argument("--methods", default="affineformer,colmap-sift",
                     help="comma-separated: affineformer (reconstruct's defaults), affineformer-refined / "
                     "affineformer-unrefined (--refine-tracks 1 / 0), "
                     "colmap-sift (default: affineformer,colmap-sift)")
    sfm.add_argument("--families", default=",".join(SFM_FAMILIES_DEFAULT),
                     help="scene families, one sequence each (default: room,clutter,street,plaza)")
    sfm.add_argument("--frames", type=int, default=40, help="frames per sequence (default 40)")
    sfm.add_argument("--size", default="640x480", help="WxH of the frames (default 640x480)")
    sfm.add_argument("--pairs", default="sequential:5", help="exhaustive, sequential or sequential:N")
    sfm.add_argument("--seed", type=int, default=SFM_SEED,
                     help=f"stream of the rendered sequences (default {SFM_SEED}, the benchmark; "
                     "reconstruct's defaults are chosen on another, 777)")
    sfm.add_argument("--reconstruct-args", default="", metavar="ARGS",
                     help="more options for the affineformer methods' reconstruct runs, in quotes "
                     "(e.g. \"--quantum 2 --prewarp none\")")
    sfm.add_argument("--cache-dir", default="~/.cache/affineformer/sfm", help="rendered sequences")
    sfm.add_argument("--work-dir", default=None, help="reconstructions (default: OUTPUT/work or a temp dir)")
    sfm.add_argument("--output", default=None, help="folder for results.json")
    sfm.add_argument("--quiet", action="store_true")
    sfm.add_argument("--pool", default=None, metavar="DIR,DIR,...",
                     help="run nothing: pool the results.json of earlier runs on other sequences (for "
                          "example one process per family) into one table, written to --output if given")
    sfm.set_defaults(func=run_sfm)


def run(args: argparse.Namespace) -> int:
    from ..errors import UserError
    from ..evaluation.benchmarks import build_benchmark
    from ..evaluation.runner import EvalConfig, evaluate, format_table, save_results
    from ..evaluation.synthetic import SYNTHETIC_DEFAULT_MAX_PAIRS
    from ..methods import METHOD_NAMES, build_method
    from ..methods.affineformer import AffineFormerMatcher
    from ..ransac import poselib_available
    from ..weights import choose_variant

    names = [n.strip() for n in args.methods.split(",") if n.strip()]
    if not names:
        raise UserError("--methods is empty")
    if len(set(names)) != len(names):
        raise UserError(f"--methods lists a method twice: {args.methods}")
    unknown = [n for n in names if n.lower() not in METHOD_NAMES]
    if unknown:
        raise UserError(f"unknown method {unknown[0]!r}; expected one of {', '.join(METHOD_NAMES)}")
    if "loftr" in (n.lower() for n in names) and not args.loftr_weights:
        raise UserError("the loftr method needs a checkpoint: --loftr-weights PATH")
    if args.estimator == "poselib" and not poselib_available():
        raise UserError("--estimator poselib needs PoseLib: pip install poselib")
    if args.max_pairs is not None and args.max_pairs < 1:
        raise UserError("--max-pairs must be at least 1")
    if args.top_k is not None and args.top_k < 1:
        raise UserError("--top-k must be at least 1")
    max_pairs = args.max_pairs
    synthetic = ("synthetic", "synthetic-plaza", "synthetic-rotated", "synthetic-zoom")
    if max_pairs is None and args.benchmark in synthetic:
        max_pairs = SYNTHETIC_DEFAULT_MAX_PAIRS
    top_k = args.top_k
    if top_k is None and args.benchmark == "hpatches":
        top_k = 1000
    bench = build_benchmark(
        args.task, args.benchmark, args.data_root, max_pairs, pairs=args.pairs, cache_dir=args.cache_dir,
        split=args.split,
    )
    if len(bench) == 0:
        raise UserError(f"{args.benchmark}: no pairs found")
    weights = None if str(args.weights).lower() == "none" else args.weights
    options = {
        "variant": args.variant,
        "weights": weights,
        "prewarp": args.prewarp,
        "precision": args.precision,
        "threshold": args.threshold,
        "min_confidence": args.min_confidence,
        "min_verified": args.min_verified,
        "rotation": args.rotation,
        "scale": args.scale,
        "loftr_weights": args.loftr_weights,
        "max_keypoints": args.max_keypoints,
        "device": args.device,
    }
    methods = [build_method(n, **options) for n in names]
    cfg = EvalConfig(estimator=args.estimator, top_k=top_k)
    results = evaluate(bench, methods, cfg, progress=not args.quiet)
    results["command"] = {
        "methods": names,
        "variant": choose_variant(args.variant, weights),
        "weights": args.weights,
        "prewarp": args.prewarp,
        "rotation": args.rotation,
        "scale": args.scale,
        "threshold": args.threshold,
        "min_confidence": args.min_confidence,
        "precision": next((m.matcher.precision for m in methods if isinstance(m, AffineFormerMatcher)),
                          args.precision),
        "max_keypoints": args.max_keypoints,
        "device": args.device,
    }
    print(format_table(results))
    for m in methods:
        if isinstance(m, AffineFormerMatcher):
            print(f"{m.name} ran in {m.matcher.precision} (--precision {args.precision})")
    if args.output:
        for path in save_results(results, args.output):
            print(f"wrote {path}")
    return 0
