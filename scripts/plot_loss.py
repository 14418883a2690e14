"""Plot the training loss of a run from its Lightning CSV log(s).

    python scripts/plot_loss.py runs/synth docs/img/loss_light.png [--smooth 25] [--medians 200]

Reads every ``metrics*.csv`` under the run folder (resumed runs write several versions), sorts the
rows by step and plots the total loss and its terms with a moving average. Prints the mean loss of the
first and last 20 log points, and with ``--medians N`` the median of every term over the first and
last N points (robust to the heavy-tailed per-batch losses of batch-1 runs).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

TERMS = ("loss", "loss_ce", "loss_cs", "loss_flow", "loss_f")


def read_rows(run: Path) -> dict[str, np.ndarray]:
    rows: dict[int, dict[str, float]] = {}
    for path in sorted(run.rglob("metrics*.csv")):
        with open(path) as f:
            for r in csv.DictReader(f):
                if r.get("step") in (None, "") or r.get("loss") in (None, ""):
                    continue
                rows[int(float(r["step"]))] = {
                    k: float(v) for k, v in r.items() if k in TERMS and v not in ("", None)
                }
    steps = np.array(sorted(rows))
    return {"step": steps, **{k: np.array([rows[s].get(k, np.nan) for s in steps]) for k in TERMS}}


def smooth(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 1 or len(x) < k:
        return x
    return np.convolve(x, np.ones(k) / k, mode="valid")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("output", type=Path)
    ap.add_argument("--smooth", type=int, default=25, help="moving-average window in log points")
    ap.add_argument("--medians", type=int, default=0, help="also print per-term medians of N points")
    args = ap.parse_args(argv)
    data = read_rows(args.run)
    if len(data["step"]) == 0:
        print(f"error: no metrics*.csv rows with a loss under {args.run}", file=sys.stderr)
        return 2
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in TERMS:
        y = data[k]
        if np.all(np.isnan(y)):
            continue
        ys = smooth(y, args.smooth)
        ax.plot(data["step"][len(y) - len(ys) :], ys, label=k, lw=2 if k == "loss" else 1)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel(f"loss (moving average of {args.smooth} log points)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.output.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(args.output)
    n = len(data["step"])
    first, last = np.nanmean(data["loss"][: min(20, n)]), np.nanmean(data["loss"][-min(20, n) :])
    print(
        f"{n} log points, steps {data['step'][0]}-{data['step'][-1]}; "
        f"mean loss first 20: {first:.2f}, last 20: {last:.2f}"
    )
    if args.medians > 0:
        m = min(args.medians, n)
        for name, part in (("first", slice(0, m)), ("last", slice(n - m, n))):
            terms = ", ".join(f"{k} {np.nanmedian(data[k][part]):.3f}" for k in TERMS if k in data)
            print(f"median of the {name} {m} log points: {terms}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
