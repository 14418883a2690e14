"""``affineformer match``: match two images, save the matches (and optional figures)."""

from __future__ import annotations

import argparse

from ..inference import PREWARP_MODES
from ..runtime import PRECISIONS

EPILOG = """\
examples:
  affineformer match a.jpg b.jpg --output matches.npz
  affineformer match a.jpg b.jpg --output m.npz --plot m.png --plot-affine affine.png
  affineformer match a.jpg b.jpg --output m.npz --geometry homography --max-size 1024 --device cuda

The .npz holds keypoints0, keypoints1 (K, 2) float32 pixels of the original images (centre of the
top-left pixel at (0, 0)), confidence (K,), and with --geometry also inliers (K,) bool and matrix
(3, 3) (H maps image 0 to image 1; F/E satisfy x1^T F x0 = 0). Exit status 2 on bad input.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "match",
        help="match two images",
        description="Match two images with AffineFormer and save the matches as .npz.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("image0", metavar="IMG0", help="first image file")
    p.add_argument("image1", metavar="IMG1", help="second image file")
    p.add_argument("-o", "--output", required=True, help="output .npz file (its folder must exist)")
    p.add_argument("--plot", metavar="PNG", help="also save a side-by-side figure of the matches")
    p.add_argument(
        "--plot-affine", metavar="PNG", help="also save the affine target patches and fusion-score heat maps"
    )
    add_matcher_arguments(p)
    p.add_argument(
        "--geometry",
        choices=("homography", "fundamental"),
        help="fit a model with OpenCV RANSAC and save the inlier mask",
    )
    p.add_argument(
        "--ransac-threshold",
        type=float,
        metavar="PX",
        help="RANSAC inlier threshold in pixels (default 3 for homography, 1 for fundamental)",
    )
    p.set_defaults(func=run)


def add_matcher_arguments(
    p: argparse.ArgumentParser, min_confidence: float | None = None, min_confidence_note: str = ""
) -> None:
    """Options shared by ``match`` and ``reconstruct``; ``min_confidence``: the command's default floor
    (None: the weights' validated one; ``min_confidence_note``: why, for the help)."""
    p.add_argument(
        "--variant", choices=("light", "full"), default=None,
        help="model size (default: the --weights file's own variant, else light)",
    )
    p.add_argument(
        "--weights",
        default="default",
        help="'default' (shipped weights), 'none' (random init) or a weights file path",
    )
    p.add_argument(
        "--max-size",
        type=int,
        metavar="PX",
        help="longest image side seen by the network (default 1600; 0 = never resize)",
    )
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N or mps (default auto)")
    add_precision_argument(p)
    p.add_argument(
        "--threshold",
        type=float,
        help="coarse match score threshold (default: the weights' validated value, 0.2 without one)",
    )
    p.add_argument(
        "--min-confidence",
        type=float,
        default=min_confidence,
        metavar="P",
        help="keep matches whose confidence is at least P; with calibrated weights (docs/weights.md) "
        "the confidence is the share of such matches that was correct on validation pairs (default "
        + ("the weights' validated value, 0 without one" if min_confidence is None else f"{min_confidence:g}")
        + f"{min_confidence_note})",
    )
    p.add_argument(
        "--min-verified",
        type=int,
        default=None,
        metavar="N",
        help="return no matches for a pair whose matches hold fewer than N fundamental-matrix inliers "
        "(the images are taken not to overlap; default: the weights' validated value, 0 = off)",
    )
    p.add_argument(
        "--prewarp",
        choices=PREWARP_MODES,
        help="two-pass matching: warp one image by this transform fitted to a first pass, match again "
        "(default: the weights' validated value, none without one; docs/design.md)",
    )
    p.add_argument(
        "--scale",
        choices=("none", "search"),
        default="none",
        help="search: also match with either image reduced to 1/2 and 0.3 and use the candidate that "
        "verifies best as the first pass (4 passes more; for close/far pairs beyond a x2 zoom; default none)",
    )
    p.add_argument(
        "--backend",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="run the network in PyTorch (default) or as an exported ONNX graph in ONNX Runtime (fp32; "
        "needs the onnx extra)",
    )
    p.add_argument(
        "--onnx",
        metavar="FILE",
        help="the exported graph for --backend onnxruntime ('affineformer export onnx'; default: "
        "export --variant / --weights once to the cache)",
    )
    p.add_argument(
        "--rotation",
        choices=("none", "search"),
        default="none",
        help="search: also try image 1 turned by 90, 180 and 270 degrees and keep the turn that verifies "
        "best (4 quick passes more; default none: pairs turned beyond about 50 degrees give few matches)",
    )


def add_precision_argument(p: argparse.ArgumentParser) -> None:
    """``--precision``, shared by every command that runs the network."""
    p.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="auto",
        help="network precision: auto (bf16 where the device has fast bf16 units, fp32 elsewhere), fp32, "
        "bf16 or fp16 autocast; geometry stays fp32 (default auto)",
    )


def weights_arg(value: str) -> str | None:
    return None if value.lower() == "none" else value


def build_matcher(args: argparse.Namespace, warn: bool = True):
    """A :class:`~affineformer.Matcher` from the shared options; model warnings (a weights file's caveat)
    become one-line notes on stderr, or are dropped with ``warn=False`` (a process that is not the first
    to build the same matcher in one command, so that the note is printed once)."""
    import sys
    import warnings

    from ..inference.matcher import Matcher
    from ..weights import choose_variant

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        matcher = Matcher(
            variant=choose_variant(args.variant, args.weights),  # scripts may parse without main
            weights=weights_arg(args.weights),
            device=args.device,
            max_size=args.max_size,
            threshold=args.threshold,
            prewarp=args.prewarp,
            precision=args.precision,
            min_confidence=getattr(args, "min_confidence", None),
            min_verified=getattr(args, "min_verified", None),
            rotation=getattr(args, "rotation", "none"),
            scale=getattr(args, "scale", "none"),
            backend=getattr(args, "backend", "torch"),
            onnx=getattr(args, "onnx", None),
        )
    for w in caught if warn else ():
        print(f"warning: {str(w.message).splitlines()[0]}", file=sys.stderr)
    return matcher


def run(args: argparse.Namespace) -> int:
    import time

    from ..errors import UserError
    from ..io import check_output_path, read_image_file

    # Cheap checks first: never run the model to then fail on an output path.
    check_output_path(args.output)
    plots = [p for p in (args.plot, args.plot_affine) if p]
    if plots:
        from ..viz import check_figure_path

        for p in plots:
            check_figure_path(p)
    if args.ransac_threshold is not None and not args.ransac_threshold > 0:
        raise UserError(f"--ransac-threshold must be positive, got {args.ransac_threshold}")
    images = [read_image_file(args.image0), read_image_file(args.image1)]

    matcher = build_matcher(args)
    start = time.perf_counter()
    loaded = [matcher.load(im, name) for im, name in zip(images, (args.image0, args.image1), strict=True)]
    result = matcher.match(
        *loaded,
        geometry=args.geometry,
        ransac_threshold=args.ransac_threshold,
        return_intermediates=bool(args.plot_affine),
    )
    elapsed = time.perf_counter() - start
    result.save(args.output)
    if args.plot or args.plot_affine:
        from ..viz import plot_affine, plot_matches

        if args.plot:
            plot_matches(images[0], images[1], result, args.plot)
        if args.plot_affine:
            plot_affine(images[0], images[1], result, args.plot_affine)
    backend = "" if matcher.backend == "torch" else ", onnxruntime"
    where = f"{matcher.device.type} ({matcher.precision}{backend})"
    print(f"{result.summary()} in {elapsed:.2f} s on {where} -> {args.output}")
    return 0
