#!/usr/bin/env python3
"""Errors of the shipped matcher on two frames of an SfM-benchmark sequence, against the exact
geometry of the rendered scene: how many matches lie on the sky (no surface), their calibrated
confidence beside that of the correct matches, and the share of matches within 1 and 3 px.

    python scripts/sequence_match_errors.py --family street --frames 0,3 [--n-frames 40] [--size 640x480]
    python scripts/sequence_match_errors.py --family room --seed 777 --n-frames 30 \
        --matches runs/sfm-defaults-r2/room/defaults --upto 8 --min-confidence 0.8

The sequence is the one `affineformer eval sfm` renders (affineformer.evaluation.sfm, seed 150004
unless ``--seed``). With ``--matches DIR`` (an ``affineformer reconstruct`` output folder of that
sequence) the cached matches of every pair among the first ``--upto`` frames are measured instead,
pooled, with the mean error vector and its radial component by distance from the image centre (a
bias that a wrong focal length or radial distortion in COLMAP's model would need).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="street")
    ap.add_argument("--frames", default="0,3")
    ap.add_argument("--n-frames", type=int, default=40)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--cache-dir", default="~/.cache/affineformer/sfm")
    ap.add_argument("--seed", type=int, default=None, help="the sequence's stream (default the benchmark's)")
    ap.add_argument("--matches", default=None, metavar="DIR", help="a reconstruct output folder")
    ap.add_argument("--upto", type=int, default=8, help="with --matches: pairs among the first N frames")
    ap.add_argument("--min-confidence", type=float, default=0.0)
    args = ap.parse_args(argv)

    import cv2

    from affineformer import Matcher
    from affineformer.data.synthetic import transfer_pixels
    from affineformer.evaluation import sfm

    w, h = (int(v) for v in args.size.split("x"))
    seed = sfm.SFM_SEED if args.seed is None else args.seed
    seq = sfm.render_sequence(args.family, args.cache_dir, seed=seed, n_frames=args.n_frames, size=(w, h))
    scene, _, K, T = sfm.sequence_setup(args.family, seed, args.n_frames, (w, h))

    def errors(i: int, j: int, kp0: np.ndarray, kp1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(on a surface, error vectors ``kp1 - truth`` (N, 2), the true positions (N, 2))."""
        on, truth, _ = transfer_pixels(scene, K, T[i], T[j], kp0)
        return on, kp1 - truth, truth

    if args.matches is not None:
        from pathlib import Path

        index = {n: k for k, n in enumerate(seq.names)}
        vec, pos, sky = [], [], 0
        for f in sorted((Path(args.matches) / "matches").glob("*.npz")):
            z = np.load(f, allow_pickle=False)
            i, j = index[str(z["name0"])], index[str(z["name1"])]
            if max(i, j) >= args.upto:
                continue
            keep = z["confidence"] >= args.min_confidence
            on, e, truth = errors(i, j, z["keypoints0"][keep], z["keypoints1"][keep])
            vec.append(e[on])
            pos.append(truth[on])
            sky += int((~on).sum())
        if not vec:
            print(f"no cached pair among the first {args.upto} frames in {args.matches}", file=sys.stderr)
            return 2
        e, p = np.concatenate(vec), np.concatenate(pos)
        err = np.linalg.norm(e, axis=1)
        near = err < 2.0
        centre = np.array([(w - 1) / 2, (h - 1) / 2])
        r = np.linalg.norm(p - centre, axis=1)
        radial = np.sum(e * (p - centre), axis=1) / np.maximum(r, 1e-9)
        print(f"{args.family} (stream {seed}), {len(err)} matches on surfaces ({sky} on the sky), "
              f"confidence >= {args.min_confidence:g}, pairs among frames 0-{args.upto - 1}: median error "
              f"{np.median(err):.3f} px, within 1 px {np.mean(err < 1):.3f}, "
              f"within 3 px {np.mean(err < 3):.3f}; mean error vector "
              f"(within 2 px) {e[near, 0].mean():+.3f} {e[near, 1].mean():+.3f} px")
        for lo, hi in ((0, 100), (100, 200), (200, 300), (300, 1e9)):
            m = near & (r >= lo) & (r < hi)
            span = f"{lo:.0f}-{hi:.0f}" if hi < 1e9 else f"{lo:.0f}+"
            print(f"  {span} px from the centre: {m.sum()} matches, mean radial error "
                  f"{radial[m].mean() if m.any() else float('nan'):+.3f} px")
        return 0

    i, j = (int(v) for v in args.frames.split(","))
    a, b = (cv2.imread(str(seq.frames / seq.names[k]), cv2.IMREAD_GRAYSCALE) for k in (i, j))
    res = Matcher("light").match(a, b)
    on, e, _ = errors(i, j, res.keypoints0, res.keypoints1)
    err = np.where(on, np.linalg.norm(e, axis=1), np.inf)
    c = res.confidence
    sky = c[~on]
    print(f"{args.family} frames {i}-{j}: {len(res)} matches, {(~on).sum()} on the sky "
          f"(median confidence {np.median(sky) if len(sky) else float('nan'):.3f}), correct (< 1 px) "
          f"median confidence {np.median(c[err < 1]):.3f}; within 1 px {np.mean(err < 1):.3f}, "
          f"within 3 px {np.mean(err < 3):.3f}, median error on surfaces {np.median(err[on]):.2f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
