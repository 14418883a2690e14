#!/usr/bin/env python3
"""Errors of the shipped matcher on two frames of an SfM-benchmark sequence, against the exact
geometry of the rendered scene: how many matches lie on the sky (no surface), their calibrated
confidence beside that of the correct matches, and the share of matches within 1 and 3 px.

    python scripts/sequence_match_errors.py --family street --frames 0,3 [--n-frames 40] [--size 640x480]

The sequence is the one `affineformer eval sfm` renders (affineformer.evaluation.sfm, seed 150004).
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
    args = ap.parse_args(argv)

    import cv2

    from affineformer import Matcher
    from affineformer.data.synthetic import cast_pixels
    from affineformer.evaluation import sfm

    w, h = (int(v) for v in args.size.split("x"))
    i, j = (int(v) for v in args.frames.split(","))
    seq = sfm.render_sequence(args.family, args.cache_dir, n_frames=args.n_frames, size=(w, h))
    scene, _, K, T = sfm.sequence_setup(args.family, sfm.SFM_SEED, args.n_frames, (w, h))
    a, b = (cv2.imread(str(seq.frames / seq.names[k]), cv2.IMREAD_GRAYSCALE) for k in (i, j))
    res = Matcher("light").match(a, b)
    hit = cast_pixels(scene, K, T[i], res.keypoints0.astype(np.float64))
    on = hit["depth"] > 0
    Xc = np.linalg.inv(K) @ np.c_[res.keypoints0[on], np.ones(on.sum())].T * hit["depth"][on]
    X = np.r_[T[i][:3, :3].T @ (Xc - T[i][:3, 3:]), np.ones((1, on.sum()))]
    q = K @ T[j][:3] @ X
    err = np.full(len(res), np.inf)
    err[on] = np.linalg.norm((q[:2] / q[2]).T - res.keypoints1[on], axis=1)
    c = res.confidence
    sky = c[~on]
    print(f"{args.family} frames {i}-{j}: {len(res)} matches, {(~on).sum()} on the sky "
          f"(median confidence {np.median(sky) if len(sky) else float('nan'):.3f}), correct (< 1 px) "
          f"median confidence {np.median(c[err < 1]):.3f}; within 1 px {np.mean(err < 1):.3f}, "
          f"within 3 px {np.mean(err < 3):.3f}, median error on surfaces {np.median(err[on]):.2f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
