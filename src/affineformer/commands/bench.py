"""``affineformer bench cost``: parameters, multiply-adds, latency and memory vs kornia's LoFTR."""

from __future__ import annotations

import argparse

from ..benchmarking import COST_IMAGES

EPILOG = """\
Wraps affineformer.benchmarking.cost (also runnable as 'python benchmarks/cost.py'): parameter
counts, multiply-adds (torch's FLOP counter / 2) at each --flops-sizes, median CPU latency and peak
memory at --latency-size, for both AffineFormer variants and kornia's LoFTR architecture (random
weights: weights do not change the cost of one pass). A model name ending in -shipped runs the
package's weights with their inference defaults (coarse threshold, refinement passes, prewarp), whose
cost depends on the pair: measure it with --images sample (a real pair), not on noise.

Examples:
  affineformer bench cost
  affineformer bench cost --models affineformer-light --latency-size 640x480 --repeats 3
  affineformer bench cost --flops-sizes 1152x1152 --no-memory --json cost.json
  affineformer bench cost --images sample \
      --models affineformer-light,affineformer-light-shipped,'loftr (kornia)'
"""

#: Options of ``affineformer.benchmarking.cost.main``, mirrored so that ``--help`` stays import-free.
_COST_OPTIONS = (
    ("--models", {"help": "comma-separated: affineformer-full, affineformer-light (append -shipped for "
                  "the shipped weights and inference defaults), 'loftr (kornia)'"}),
    ("--repeats", {"type": int, "help": "latency repeats (median reported)"}),
    ("--latency-size", {"help": "WxH for latency and memory (default 640x480)"}),
    ("--flops-sizes", {"help": "comma-separated WxH for multiply-adds (default 1152x1152,640x480)"}),
    ("--threads", {"type": int, "help": "torch CPU threads"}),
    ("--no-memory", {"action": "store_true", "help": "skip the peak-memory subprocesses"}),
    ("--json", {"help": "also write the rows to this JSON file"}),
    ("--images", {"choices": COST_IMAGES, "help": "input: noise (default) or the sample pair"}),
    ("--precisions", {"help": "comma-separated fp32, bf16, fp16: every model in each (default fp32)"}),
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bench",
        help="cost benchmarks (parameters, MACs, latency, memory)",
        description="Benchmarks of the model's cost.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="bench_task", metavar="BENCHMARK", required=True)
    cost = sub.add_parser(
        "cost",
        help="parameters, multiply-adds, latency, memory vs LoFTR",
        description="Parameters, multiply-adds, latency and memory vs kornia's LoFTR.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for flag, kw in _COST_OPTIONS:
        cost.add_argument(flag, default=None, **kw)
    cost.set_defaults(func=run)


def cost_argv(args: argparse.Namespace) -> list[str]:
    """The given options of ``args`` as an argument list for ``benchmarking.cost.main``."""
    argv: list[str] = []
    for flag, kw in _COST_OPTIONS:
        value = getattr(args, flag[2:].replace("-", "_"), None)
        if kw.get("action") == "store_true":
            if value:
                argv.append(flag)
        elif value is not None:
            argv += [flag, str(value)]
    return argv


def run(args: argparse.Namespace) -> int:
    from ..errors import UserError

    try:
        from ..benchmarking import cost
    except ImportError as exc:
        raise UserError(f"the cost benchmark cannot be imported: {exc}") from exc
    try:
        return int(cost.main(cost_argv(args)) or 0)
    except SystemExit as exc:  # argparse inside the benchmark rejected a value
        return exc.code if isinstance(exc.code, int) else 2
