"""``reconstruct``'s matching stage in one process against several (``--jobs``), on the same pairs, in
one run: each repeat matches the pairs into a fresh cache with every setting, in alternating order
(ABBA...), so that the machine's drift hits both alike; the ratio of each repeat is printed, then the
median ratio. The time counts what a user waits for: the workers' start and model loading included.

    python benchmarks/match_processes.py [--family street] [--frames 16] [--jobs 1,2] [--repeats 4]

The pairs are the ``sequential:5`` pairs of a rendered 640x480 sequence (default the SfM benchmark's
street, stream 150004), matched with the shipped weights at their defaults. The cached matches of
every setting are compared with the first's: they must agree to the bit.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="street")
    ap.add_argument("--seed", type=int, default=150004)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--jobs", default="1,2")
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--cache-dir", default="~/.cache/affineformer/sfm")
    args = ap.parse_args(argv)

    import numpy as np

    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import PairMatcher, matcher_settings, settle_options
    from affineformer.evaluation import sfm
    from affineformer.sfm import make_pairs
    from affineformer.sfm.pipeline import match_pairs

    seq = sfm.render_sequence(args.family, Path(args.cache_dir).expanduser(), seed=args.seed,
                              n_frames=args.frames)
    pairs = make_pairs(list(seq.names), "sequential:5")
    rargs = build_parser().parse_args(["reconstruct", str(seq.frames), "unused", "--quiet"])
    settle_options(rargs)
    settings = matcher_settings(rargs)
    jobs = [int(j) for j in args.jobs.split(",")]
    seconds: dict[int, list[float]] = {j: [] for j in jobs}
    work = Path(tempfile.mkdtemp(prefix="match-processes-"))
    try:
        for r in range(args.repeats):
            order = jobs if r % 2 == 0 else jobs[::-1]
            for j in order:
                cache = work / f"r{r}-j{j}"
                t = time.perf_counter()
                match_pairs(pairs, PairMatcher(rargs, seq.frames), cache, settings, progress=False, jobs=j)
                seconds[j].append(time.perf_counter() - t)
            first = sorted((work / f"r{r}-j{jobs[0]}").glob("*.npz"))
            for j in jobs[1:]:
                for f in first:
                    a, b = np.load(f), np.load(work / f"r{r}-j{j}" / f.name)
                    for k in ("keypoints0", "keypoints1", "confidence"):
                        if not np.array_equal(a[k], b[k]):
                            print(f"error: --jobs {j} gave other matches than --jobs {jobs[0]} "
                                  f"({f.name}, {k})")
                            return 1
            base = seconds[jobs[0]][-1]
            print(f"repeat {r}: " + ", ".join(f"--jobs {j} {seconds[j][-1]:.1f} s" for j in jobs)
                  + "".join(f", x{base / seconds[j][-1]:.2f} with --jobs {j}" for j in jobs[1:]), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{len(pairs)} pairs of {seq.name} (sequential:5), {args.repeats} repeats, the same matches "
          "to the bit")
    for j in jobs[1:]:
        ratios = [a / b for a, b in zip(seconds[jobs[0]], seconds[j], strict=True)]
        print(f"--jobs {j} against --jobs {jobs[0]}: median speed-up x{statistics.median(ratios):.2f} "
              f"(repeats: {', '.join(f'{x:.2f}' for x in ratios)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
