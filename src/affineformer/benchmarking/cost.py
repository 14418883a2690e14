"""Cost benchmark: parameters, multiply-adds, CPU latency and peak memory of both AffineFormer
variants against kornia's LoFTR architecture (random weights: weights do not change the cost).

AffineFormer runs as :class:`affineformer.Matcher` deploys it (BatchNorm folded into the
convolutions); kornia's LoFTR as shipped, and in channels-last layout for a like-for-like comparison.

Multiply-adds are torch's FLOP counter divided by 2 (it counts 2 FLOPs per multiply-add; the paper's
"GFLOPs" are multiply-adds). Latencies are medians over interleaved repeats in one process, so the
ratios to LoFTR are meaningful on a shared machine even when absolute times drift. Peak memory is the
peak resident-set growth of a fresh subprocess running one forward pass.

A model name ending in ``-shipped`` runs the package's weights with their inference defaults (more
coarse matches and refinement passes than the paper's single pass, and a second, prewarped pass when
the pair needs one); its cost depends on the pair, so measure it on a real one (``--images sample``:
the bundled sample pair, resized).

A name ending in ``@bf16`` or ``@fp16`` runs that model under autocast to that dtype (AffineFormer keeps
its geometry in fp32, docs/design.md "Mixed precision"); kornia's LoFTR under the same autocast is the
like-for-like baseline. ``--precisions fp32,bf16`` adds every model in every listed precision.
``@onnxruntime`` runs an AffineFormer model as its exported fp32 ONNX graph in ONNX Runtime
(:mod:`affineformer.inference.onnx_backend`; exported once to the cache folder); the baselines have
no such row. Its multiply-adds are counted on the torch network it was exported from.

Run: ``python benchmarks/cost.py`` or ``affineformer bench cost``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import torch

from affineformer.benchmarking import COST_IMAGES
from affineformer.errors import UserError

PAPER = {  # Tab. "cost" of the paper (parameters in M, G multiply-adds at 1152x1152)
    "affineformer-full": {"params_m": 12.8, "gmacs_1152": 1678},
    "affineformer-light": {"params_m": 2.1, "gmacs_1152": 265},
    "loftr (kornia)": {"params_m": 11.1, "gmacs_1152": 1767},
}

#: kornia's LoFTR as shipped, and the same with its weights in channels-last layout (the memory-layout
#: speed-up AffineFormer uses, applied to the baseline too, for a like-for-like comparison).
BASELINES = ("loftr (kornia)", "loftr (kornia) channels-last")


#: Suffix of a model name that runs the shipped weights with their inference defaults (coarse
#: threshold, refinement passes, prewarp) instead of random weights and the paper's single pass.
SHIPPED = "-shipped"

#: Input pairs of :func:`make_batch` (defined with the package, where the CLI reads them import-free).
IMAGES = COST_IMAGES


class ShippedMatcher(torch.nn.Module):
    """The shipped configuration of ``variant`` as a user runs it: the network with the weights'
    inference defaults inside the matcher layer (:class:`affineformer.Matcher`, prewarp included),
    on the given images without resizing. ``forward`` takes the batch of :func:`make_batch`."""

    def __init__(self, variant: str, precision: str = "fp32") -> None:
        super().__init__()
        from affineformer.inference.matcher import Matcher

        backend = {"precision": precision} if precision not in RUNTIMES else {"backend": precision}
        self.matcher = Matcher(variant, weights="default", device="cpu", max_size=0, **backend)
        self.network = self.matcher.model  # registered, so that parameters() counts it

    def forward(self, batch: dict):
        return self.matcher.match(batch["image0"], batch["image1"])


#: ``model@RUNTIME``: the model in another runtime than PyTorch.
RUNTIMES = ("onnxruntime",)


class OnnxRuntimeNetwork(torch.nn.Module):
    """``variant``'s network (random weights, the paper's settings) exported to ONNX and run by ONNX
    Runtime; ``flops_model`` (registered, so ``parameters()`` counts it) is the torch network it was
    exported from."""

    def __init__(self, variant: str) -> None:
        super().__init__()
        from affineformer.inference.matcher import INIT_SEED
        from affineformer.inference.onnx_backend import OnnxNetwork, cached_export
        from affineformer.weights import build_model

        torch.manual_seed(INIT_SEED)
        self.flops_model = build_model(variant, weights=None).fold_batchnorm()
        self.network = OnnxNetwork(cached_export(variant, None))

    def forward(self, batch: dict):
        return self.network(batch)


class Autocast(torch.nn.Module):
    """``model`` run under autocast to ``precision`` ("bf16" or "fp16") on the CPU."""

    def __init__(self, model: torch.nn.Module, precision: str) -> None:
        super().__init__()
        self.model, self.precision = model, precision

    def forward(self, batch: dict):
        from affineformer.runtime import autocast

        with autocast(self.precision, "cpu"):
            return self.model(batch)


def split_precision(name: str) -> tuple[str, str]:
    """``"model@bf16"`` -> ``("model", "bf16")``; no suffix -> fp32."""
    from affineformer.runtime import PRECISIONS

    base, _, precision = name.partition("@")
    precision = precision or "fp32"
    if (precision not in PRECISIONS and precision not in RUNTIMES) or precision == "auto":
        raise UserError(f"unknown precision {precision!r} in model {name!r}: use @fp32, @bf16, @fp16 "
                        "or @onnxruntime")
    return base, precision


def make_model(name: str) -> torch.nn.Module:
    """``affineformer-{full,light}`` (random weights, the paper's settings), the same with
    :data:`SHIPPED` appended (the package's weights and defaults), or one of :data:`BASELINES`; any of
    them with ``@bf16`` / ``@fp16`` appended (autocast)."""
    from affineformer.model import PRESETS

    base, precision = split_precision(name)
    if base in BASELINES:
        if precision in RUNTIMES:
            raise UserError(f"{base} has no {precision} row: only AffineFormer models are exported")
        from kornia.feature import LoFTR

        model = LoFTR(pretrained=None).eval()
        model = model.to(memory_format=torch.channels_last) if "channels-last" in base else model
        return model if precision == "fp32" else Autocast(model, precision).eval()
    parts = base.removesuffix(SHIPPED).split("-")
    if len(parts) != 2 or parts[0] != "affineformer" or parts[1] not in PRESETS:
        names = ", ".join(f"affineformer-{v}" for v in PRESETS)
        raise UserError(f"unknown model {name!r}: use {names} (either with {SHIPPED!r} appended) "
                        f"or one of {', '.join(BASELINES)}, optionally with @bf16 or @fp16")
    if base.endswith(SHIPPED):  # the matcher layer applies the precision itself, as for a user
        return ShippedMatcher(parts[1], precision).eval()
    if precision in RUNTIMES:
        return OnnxRuntimeNetwork(parts[1]).eval()
    from affineformer.weights import build_model

    # the network as the Matcher deploys it: BatchNorm folded into the convolutions
    model = build_model(parts[1], weights=None).fold_batchnorm()
    return model if precision == "fp32" else Autocast(model, precision).eval()


def make_batch(h: int, w: int, seed: int = 0, images: str = "noise") -> dict:
    """``{"image0", "image1"}`` ``(1, 1, h, w)`` in [0, 1]: uniform noise, or with ``images="sample"``
    the bundled sample pair resized to ``w x h`` (real content, so the number of coarse matches, and
    with it the refinement's cost, is that of a real pair once the weights are trained)."""
    if images == "sample":
        from pathlib import Path

        import cv2

        from affineformer.data.common import read_gray

        assets = Path(__file__).resolve().parents[1] / "assets"
        pair = (cv2.resize(read_gray(assets / f"sample{i}.jpg"), (w, h)) for i in (0, 1))
        return {f"image{i}": torch.from_numpy(img)[None, None] for i, img in enumerate(pair)}
    if images not in IMAGES:
        raise UserError(f"unknown --images {images!r}: use {' or '.join(IMAGES)}")
    g = torch.Generator().manual_seed(seed)
    return {"image0": torch.rand(1, 1, h, w, generator=g), "image1": torch.rand(1, 1, h, w, generator=g)}


def count_gmacs(model: torch.nn.Module, h: int, w: int, images: str = "noise") -> float:
    from torch.utils.flop_counter import FlopCounterMode

    model = getattr(model, "flops_model", model)  # another runtime: the torch network it runs
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(make_batch(h, w, images=images))
    return counter.get_total_flops() / 2e9


def _vm_hwm_mb() -> float:
    """Peak resident set of this process image (``VmHWM``; unlike ``ru_maxrss`` it is not inherited
    from the parent across fork + exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("VmHWM not available")


def peak_memory_mb(name: str, h: int, w: int, images: str = "noise") -> float:
    """Peak RSS growth (MB) of one forward pass, measured in a fresh process (Linux)."""
    code = (
        "import torch;"
        "from affineformer.benchmarking.cost import make_model, make_batch, _vm_hwm_mb;"
        f"m = make_model({name!r}); b = make_batch({h}, {w}, images={images!r});"
        "base = _vm_hwm_mb(); torch.set_grad_enabled(False); m(b);"
        "print(_vm_hwm_mb() - base)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def run(
    models: list[str],
    repeats: int,
    latency_hw: tuple[int, int],
    flops_sizes: list[tuple[int, int]],
    threads: int | None,
    memory: bool,
    images: str = "noise",
) -> list[dict]:
    if threads:
        torch.set_num_threads(threads)
    built = {n: make_model(n) for n in models}
    rows = {
        n: {"model": n, "params_m": sum(p.numel() for p in m.parameters()) / 1e6} for n, m in built.items()
    }
    for n, m in built.items():
        for h, w in flops_sizes:
            rows[n][f"gmacs_{w}x{h}"] = count_gmacs(m, h, w, images)
    batch = make_batch(*latency_hw, images=images)
    times: dict[str, list[float]] = {n: [] for n in models}
    with torch.inference_mode():
        for m in built.values():  # warm-up
            m(batch)
        for _ in range(repeats):  # interleaved, so drift affects every model alike
            for n, m in built.items():
                t0 = time.perf_counter()
                m(batch)
                times[n].append(time.perf_counter() - t0)
    ratio_to = {"latency_vs_loftr": BASELINES[0], "latency_vs_loftr_cl": BASELINES[1],
                "latency_vs_loftr_bf16": f"{BASELINES[0]}@bf16"}
    for n in models:
        rows[n]["latency_ms"] = 1000 * statistics.median(times[n])
        for key, base in ratio_to.items():
            if base in times:
                rows[n][key] = statistics.median(times[n]) / statistics.median(times[base])
        if memory:
            rows[n]["peak_mem_mb"] = peak_memory_mb(n, *latency_hw, images)
    return list(rows.values())


def format_table(rows: list[dict], latency_hw: tuple[int, int]) -> str:
    keys = [k for k in rows[0] if k != "model"]
    head = "| model | " + " | ".join(keys) + " | paper params (M) | paper G MACs @1152 |"
    lines = [head, "|" + "---|" * (len(keys) + 3)]
    for r in rows:
        p = PAPER.get(split_precision(r["model"])[0].replace(" channels-last", ""), {})
        vals = [f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys]
        lines.append(
            f"| {r['model']} | "
            + " | ".join(vals)
            + f" | {p.get('params_m', '')} | {p.get('gmacs_1152', '')} |"
        )
    lines.append(
        f"(latency: median CPU forward at {latency_hw[1]}x{latency_hw[0]}, torch threads = "
        f"{torch.get_num_threads()})"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", default="affineformer-full,affineformer-light," + ",".join(BASELINES))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--latency-size", default="640x480", help="WxH for latency and memory")
    ap.add_argument("--flops-sizes", default="1152x1152,640x480", help="comma-separated WxH")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--images", default="noise", choices=IMAGES,
                    help="input pair: uniform noise, or the bundled sample pair resized")
    ap.add_argument("--precisions", default="fp32",
                    help="comma-separated: run every model of --models in each "
                    "(fp32, bf16, fp16, onnxruntime)")
    args = ap.parse_args(argv)

    def hw(s: str) -> tuple[int, int]:
        w, h = (int(v) for v in s.lower().split("x"))
        return h, w

    try:
        names = [m.strip() for m in args.models.split(",")]
        precisions = [p.strip() for p in args.precisions.split(",")]
        for p in precisions:
            split_precision(f"x@{p}")  # one-line error for an unknown precision
        names = [
            n if p == "fp32" else f"{n}@{p}"
            for p in precisions
            for n in names
            if not (p in RUNTIMES and n in BASELINES)  # the baselines are not exported
        ]
        rows = run(
            names,
            args.repeats,
            hw(args.latency_size),
            [hw(s) for s in args.flops_sizes.split(",")],
            args.threads,
            not args.no_memory,
            args.images,
        )
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(rows, hw(args.latency_size)))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
