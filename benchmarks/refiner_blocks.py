"""The fine refiner at inference on a CPU, in blocks of ``refinement.CPU_BLOCK`` points against all points
at once, in one process: the track refinement's call (:func:`affineformer.sfm.refine.refine_to_reference`,
the model's passes on ``--points`` random points of two random fine maps) and one pair's matching
(the bundled sample pair). Prints both timings, their ratio and the largest difference of the outputs.

    python benchmarks/refiner_blocks.py [--points 6000] [--repeats 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def best_of(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=6000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    from affineformer import Matcher
    from affineformer.model import refinement
    from affineformer.sfm.refine import refine_to_reference

    torch.set_num_threads(args.threads)
    matcher = Matcher()
    model = matcher.model
    g = torch.Generator().manual_seed(0)
    f0 = torch.randn(1, model.refiner.proj.in_features, 240, 320, generator=g)
    f1 = torch.randn(f0.shape, generator=g)
    p0 = torch.rand(args.points, 2, generator=g) * torch.tensor([600.0, 440.0]) + 20.0
    p1 = p0 + torch.randn(args.points, 2, generator=g)
    assets = Path(__file__).resolve().parents[1] / "src" / "affineformer" / "assets"
    img0, img1 = (str(assets / f"sample{i}.jpg") for i in (0, 1))

    def refine():
        with torch.inference_mode():
            return refine_to_reference(model, f0, f1, p0, p1).numpy()

    def match():
        return matcher.match(img0, img1).keypoints1

    block = refinement.CPU_BLOCK
    print(f"cpu, {args.threads} thread(s), precision {matcher.precision}, "
          f"{model.config.fine_iterations} passes, block {block}")
    results = {}
    for name, size in (("all at once", 10**9), (f"blocks of {block}", block)):
        refinement.CPU_BLOCK = size
        results[name] = best_of(refine, args.repeats) + best_of(match, args.repeats)
    refinement.CPU_BLOCK = block
    (ta, ra, ma, ka), (tb, rb, mb, kb) = results.values()
    print(f"refine_to_reference, {args.points} points: all at once {ta * 1e3:.0f} ms, "
          f"blocks {tb * 1e3:.0f} ms "
          f"({ta / tb:.2f}x); largest difference {np.abs(ra - rb).max():.2g} px")
    same = ka.shape == kb.shape and bool(np.allclose(ka, kb, atol=1e-4))
    print(f"match, sample pair ({len(kb)} matches): all at once {ma * 1e3:.0f} ms, "
          f"blocks {mb * 1e3:.0f} ms ({ma / mb:.2f}x); same matches: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
