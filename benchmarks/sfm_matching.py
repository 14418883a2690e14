"""Matching throughput of ``reconstruct``'s pairs: one pair per forward pass with the backbone feature
cache (what ``reconstruct`` does) against ``Matcher.match_batch`` with several pairs per pass (the
batching of pairs whose images pad to the same size), in one process on the same pairs.

    python benchmarks/sfm_matching.py [--family room] [--frames 12] [--batch-sizes 2,4] [--repeats 2]

The pairs are the ``sequential:5`` pairs of a rendered 640x480 validation sequence (stream 777).
Prints pairs/s per mode and the ratio to the one-pair mode; absolute times drift on a shared
machine, the ratios of one run are what to compare. Each mode's total match count is printed beside
it (batching pads images the way a single pass does, so the counts should agree up to rounding).
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="room")
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--batch-sizes", default="2,4")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cache-dir", default="~/.cache/affineformer/sfm")
    args = ap.parse_args(argv)

    from affineformer import Matcher
    from affineformer.evaluation import sfm
    from affineformer.sfm import make_pairs

    seq = sfm.render_sequence(args.family, args.cache_dir, seed=777, n_frames=args.frames)
    pairs = make_pairs(seq.names, "sequential:5")
    paths = [(seq.frames / a, seq.frames / b) for a, b in pairs]
    m = Matcher("light", feature_cache=16)
    m.match(*paths[0])  # warm-up

    def one_by_one(loaded):
        return [m.match(loaded[a], loaded[b]) for a, b in paths]

    def batched(n: int):
        return lambda loaded: m.match_batch([(loaded[a], loaded[b]) for a, b in paths], batch_size=n)

    modes = {"one pair per pass (feature cache)": one_by_one}
    modes |= {f"{n} pairs per pass": batched(int(n)) for n in args.batch_sizes.split(",")}
    rates, counts = {}, {}
    for _ in range(args.repeats):  # interleaved, so that drift hits every mode alike
        for name, fn in modes.items():
            loaded = {p: m.load(p) for pair in paths for p in pair}  # new images: no cached features
            t = time.perf_counter()
            out = fn(loaded)
            rate = len(paths) / (time.perf_counter() - t)
            rates[name] = max(rates.get(name, 0.0), rate)
            counts[name] = sum(len(r.confidence) for r in out)
    print(f"{len(paths)} pairs of {seq.name} (sequential:5), {m.device.type} ({m.precision}), "
          f"best of {args.repeats}")
    base = rates["one pair per pass (feature cache)"]
    for name, rate in rates.items():
        print(f"{name:36s} {rate:5.2f} pairs/s  x{rate / base:4.2f}  {counts[name]} matches")
    return 0


if __name__ == "__main__":
    sys.exit(main())
