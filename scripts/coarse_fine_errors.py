"""Where do AffineFormer's homography matches go wrong: the coarse cell or the fine refinement?

    python scripts/coarse_fine_errors.py [--weights default|PATH] [--data-root LIST] [--max-pairs 8]
        [--threshold T] [--passes N]

For each pair of the synthetic homography benchmark (collages, or the photos of ``--data-root``)
prints the number of matches, the fraction whose coarse cell centre lies within 8 / 4 px of the
truth, the fraction of refined matches within 3 / 1 px, and the median coarse and refined errors of
the matches whose coarse cell is right (< 8 px), and for those the least-squares slope of the refined
error on the coarse error (0: the refinement removes the coarse error, 1: it leaves it) and their mean
refined residual (a systematic offset of the refinement shows here).
``--threshold`` / ``--passes`` override the weights' inference defaults.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="default")
    ap.add_argument("--variant", default="light")
    ap.add_argument("--data-root", default=None)
    ap.add_argument("--max-pairs", type=int, default=8)
    ap.add_argument("--threshold", type=float, default=None, help="coarse match threshold")
    ap.add_argument("--passes", type=int, default=None, help="refinement passes (fine_iterations)")
    args = ap.parse_args(argv)
    from affineformer import build_model
    from affineformer.evaluation.synthetic import SyntheticHomography
    from affineformer.geometry import apply_homography
    from affineformer.methods.base import to_tensor

    overrides = {k: v for k, v in (("match_threshold", args.threshold), ("fine_iterations", args.passes))
                 if v is not None}
    model = build_model(args.variant, weights=args.weights, **overrides)
    for pair in SyntheticHomography(data_root=args.data_root, max_pairs=args.max_pairs):
        batch = {"image0": to_tensor(pair.image0), "image1": to_tensor(pair.image1)}
        with torch.no_grad():
            f = model.extract(batch, keep_sim=False)
            mt = model.coarse_matches(f)
            ref = model.refine(f, mt["b_ids"], mt["i_ids"], mt["j_ids"])
        gt = apply_homography(pair.H_0to1, ref["keypoints0"].double().numpy())[0]
        rc = ref["center1"].double().numpy() - gt
        rf = ref["keypoints1"].double().numpy() - gt
        ec, ef = np.linalg.norm(rc, axis=1), np.linalg.norm(rf, axis=1)
        ok = ec < 8
        med = "-"
        if ok.any():
            slope = float((rf[ok] * rc[ok]).sum() / max((rc[ok] ** 2).sum(), 1e-12))
            dx, dy = rf[ok].mean(0)
            med = (f"{np.median(ec[ok]):.2f} / {np.median(ef[ok]):.2f}, slope {slope:.2f}, "
                   f"mean refined residual ({dx:+.2f}, {dy:+.2f}) px")
        print(f"difficulty {pair.info['difficulty']:.2f}: {len(ec)} matches, coarse <8px {np.mean(ok):.2f} "
              f"<4px {np.mean(ec < 4):.2f}, fine <3px {np.mean(ef < 3):.2f} <1px {np.mean(ef < 1):.2f}, "
              f"median coarse / fine error where coarse <8px: {med}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
