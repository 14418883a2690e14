"""``affineformer export onnx``: write the network as an ONNX graph with dynamic image sizes."""

from __future__ import annotations

import argparse

EPILOG = """\
examples:
  affineformer export onnx --output affineformer-light.onnx
  affineformer export onnx --variant light --weights my.safetensors --output my.onnx
  affineformer match a.jpg b.jpg --output m.npz --backend onnxruntime --onnx affineformer-light.onnx

The graph matches one pair: inputs image0 (1, 1, H0, W0) float32 in [0, 1], mask0 (1, H0, W0) bool,
image1, mask1 (sides multiples of 32, up to 4096; the two sizes may differ) and threshold () float32;
outputs keypoints0, keypoints1 (K, 2) float32 pixels and confidence (K,). The weights' validated
inference defaults and the model config are in the file's metadata (key "affineformer").
Needs the onnx extra: pip install 'affineformer[onnx]'.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export the network (ONNX)",
        description="Export the AffineFormer network for other runtimes.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("format", choices=("onnx",), help="the export format")
    p.add_argument("-o", "--output", required=True, help="output .onnx file (its folder must exist)")
    p.add_argument(
        "--variant", choices=("light", "full"), default=None,
        help="model size (default: the --weights file's own variant, else light)",
    )
    p.add_argument(
        "--weights",
        default="default",
        help="'default' (shipped weights), 'none' (random init) or a weights file path",
    )
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default 18)")
    p.add_argument(
        "--fine-iterations",
        type=int,
        default=None,
        metavar="N",
        help="refinement passes baked into the graph (default: the weights' validated value)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    import warnings

    from ..inference.onnx_backend import DEFAULT_OPSET, export_onnx, read_metadata
    from ..weights import choose_variant
    from .match import weights_arg

    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = export_onnx(
            args.output,
            variant=choose_variant(args.variant, args.weights),
            weights=weights_arg(args.weights),
            opset=args.opset or DEFAULT_OPSET,
            fine_iterations=args.fine_iterations,
        )
    for w in caught:  # e.g. untrained full weights; the exporter's own warnings are silenced inside
        print(f"warning: {str(w.message).splitlines()[0]}", file=sys.stderr)
    meta = read_metadata(path)
    inf = meta["inference"]
    print(
        f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, opset {meta['opset']}, {meta['variant']}, "
        f"threshold {inf['match_threshold']}, {inf['fine_iterations']} refinement passes, "
        f"prewarp {inf.get('prewarp', 'none')}) in {time.perf_counter() - start:.0f} s"
    )
    return 0
