"""Window reads of a fine map in planar (NCHW) against channels-last memory format, in one process: the
bilinear ``w x w`` reads of :func:`affineformer.model.sampling.sample_windows` of ``--points`` random
windows of a random 240 x 320 fine map (a 640 x 480 image at 1/2), and the track refinement's
:func:`affineformer.sfm.refine.refine_to_reference` (the model's passes, under the matcher's precision)
on maps as the refinement caches them (``window_ready``: fp32, channels-last) against planar fp32 ones.
Prints both timings, their ratio and whether the outputs are the same to the bit.

    python benchmarks/window_reads.py [--points 4096] [--repeats 5] [--threads 1]
"""

from __future__ import annotations

import argparse

from refiner_blocks import best_of  # the sibling benchmark's best-of-N timer (run as a script from here)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import torch

    from affineformer import Matcher
    from affineformer.model.sampling import sample_windows, window_ready
    from affineformer.runtime import autocast
    from affineformer.sfm.refine import refine_to_reference

    torch.set_num_threads(args.threads)
    matcher = Matcher()
    model = matcher.model
    g = torch.Generator().manual_seed(0)
    planar = [torch.randn(1, model.refiner.proj.in_features, 240, 320, generator=g) for _ in range(2)]
    ready = [window_ready(f) for f in planar]
    p0 = torch.rand(args.points, 2, generator=g) * torch.tensor([600.0, 440.0]) + 20.0
    p1 = p0 + torch.randn(args.points, 2, generator=g)
    b_ids = torch.zeros(args.points, dtype=torch.long)
    print(f"cpu, {args.threads} thread(s), precision {matcher.precision}, {args.points} points, "
          f"{model.config.fine_iterations} passes, window {model.refiner.w}")

    def reads(maps):
        def run():
            with torch.inference_mode():
                return sample_windows(maps[1], b_ids, p1 / 2.0, model.refiner.w)
        return run

    def refine(maps):
        def run():
            with torch.inference_mode(), autocast(matcher.precision, matcher.device):
                return refine_to_reference(model, maps[0], maps[1], p0, p1)
        return run

    for name, make in (("sample_windows", reads), ("refine_to_reference", refine)):
        (tp, op), (tr, orr) = best_of(make(planar), args.repeats), best_of(make(ready), args.repeats)
        print(f"{name}: planar {tp * 1e3:.1f} ms, channels-last {tr * 1e3:.1f} ms ({tp / tr:.2f}x); "
              f"same to the bit: {torch.equal(op, orr)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
