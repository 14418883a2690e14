"""Time the parts of one training step (data, forward + losses, backward) for a config.

    python scripts/profile_train_step.py configs/synthetic-light.yaml [--steps 3]

Prints median seconds per part over ``--steps`` steps (after one warm-up step), to pick a resolution
and batch size that learn the most per hour on the machine at hand.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config")
    ap.add_argument("--steps", type=int, default=3)
    args = ap.parse_args(argv)
    import torch

    from affineformer.training.config import load_config
    from affineformer.training.data import PairDataModule
    from affineformer.training.module import AffineFormerModule
    from affineformer.training.run import _plain

    cfg = load_config(args.config)
    module = AffineFormerModule(cfg.model.to_dict(), loss=_plain(cfg.loss), optim=_plain(cfg.optim)).train()
    opt = torch.optim.AdamW(module.parameters(), lr=1e-4)
    data = PairDataModule(cfg.data, seed=0)
    data.setup("fit")
    loader = iter(data.train_dataloader())
    times: dict[str, list[float]] = {"data": [], "forward+loss": [], "backward+step": []}
    for k in range(args.steps + 1):
        t0 = time.perf_counter()
        batch = next(loader)
        t1 = time.perf_counter()
        loss = module.compute_losses(batch)["loss"]
        t2 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        opt.step()
        t3 = time.perf_counter()
        if k:  # skip the warm-up step
            for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                times[name].append(dt)
    total = sum(statistics.median(v) for v in times.values())
    b = batch["image0"].shape
    print(f"batch {b[0]} x {b[-1]}x{b[-2]}, torch threads {torch.get_num_threads()}")
    for name, v in times.items():
        print(f"{name:>14}: {statistics.median(v):.2f} s ({100 * statistics.median(v) / total:.0f} %)")
    print(f"{'total':>14}: {total:.2f} s/step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
