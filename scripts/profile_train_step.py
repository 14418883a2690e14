"""Time the parts of one training step (data, forward + losses, backward) for a config, in fp32 and
under bf16 autocast (what Lightning's ``--precision bf16-mixed`` runs).

    python scripts/profile_train_step.py configs/synthetic-light-stage7.yaml [--steps 3] [--precision 32,bf16]

Every precision sees the same batches (drawn once, before timing) and starts from the same weights,
and the precisions alternate step by step, so drift of a shared machine affects both alike. Prints the
median seconds per part over ``--steps`` steps (after one warm-up step each) and the speed-up over
fp32, to pick a resolution, batch size and precision that learn the most per hour on this machine.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import statistics
import sys
import time

PRECISIONS = {"32": None, "bf16": "bf16", "16": "fp16"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--precision", default="32,bf16", help="comma-separated: 32, bf16, 16 (default 32,bf16)")
    args = ap.parse_args(argv)
    import torch

    from affineformer.runtime import autocast
    from affineformer.training.config import load_config
    from affineformer.training.data import PairDataModule
    from affineformer.training.module import AffineFormerModule
    from affineformer.training.run import _plain

    names = [p.strip() for p in args.precision.split(",")]
    unknown = [p for p in names if p not in PRECISIONS]
    if unknown:
        choices = ", ".join(PRECISIONS)
        print(f"error: unknown precision(s) {', '.join(unknown)}; use {choices}", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    torch.manual_seed(0)
    base = AffineFormerModule(cfg.model.to_dict(), loss=_plain(cfg.loss), optim=_plain(cfg.optim)).train()
    runs = {}
    for name in names:
        module = copy.deepcopy(base)
        runs[name] = (module, torch.optim.AdamW(module.parameters(), lr=1e-4))
    data = PairDataModule(cfg.data, seed=0)
    data.setup("fit")
    loader = iter(data.train_dataloader())
    t0 = time.perf_counter()
    batches = [next(loader) for _ in range(args.steps + 1)]
    data_s = (time.perf_counter() - t0) / len(batches)
    times = {n: {"forward+loss": [], "backward+step": []} for n in names}
    for k, batch in enumerate(batches):
        for name, (module, opt) in runs.items():
            p = PRECISIONS[name]
            ctx = contextlib.nullcontext() if p is None else autocast(p, "cpu")
            t1 = time.perf_counter()
            with ctx:
                loss = module.compute_losses(batch)["loss"]
            t2 = time.perf_counter()
            opt.zero_grad()
            loss.backward()
            opt.step()
            t3 = time.perf_counter()
            if k:  # skip the warm-up step
                times[name]["forward+loss"].append(t2 - t1)
                times[name]["backward+step"].append(t3 - t2)
    b = batches[0]["image0"].shape
    threads = torch.get_num_threads()
    print(f"batch {b[0]} x {b[-1]}x{b[-2]}, torch threads {threads}, data {data_s:.2f} s/step")
    totals = {}
    for name, parts in times.items():
        totals[name] = sum(statistics.median(v) for v in parts.values())
        cells = ", ".join(f"{part} {statistics.median(v):.2f} s" for part, v in parts.items())
        print(f"{name:>5}: {cells}, total {totals[name]:.2f} s/step (+ data {data_s:.2f} s)")
    if "32" in totals:
        for name, total in totals.items():
            if name != "32":
                print(f"{name:>5}: {totals['32'] / total:.2f}x faster than fp32 (model step, data excluded)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
