"""How precise are each method's matches on the real pairs, in pixels?

    python benchmarks/real_epipolar_px.py --split val --methods affineformer,sift,aliked+lightglue

For every match of every overlapping pair of the ``real`` benchmark (scripts/build_real_benchmark.py):
its distance to the true epipolar line in the image the method saw, ``sqrt(d / 2) * f`` with ``d``
the squared symmetric epipolar distance of :func:`affineformer.evaluation.metrics.symmetric_epipolar_distance`
(K-normalised) and ``f`` the focal length in that image's pixels. The table gives the share of
matches within 0.5 px (the pose estimator's inlier threshold), 1, 2 and 4 px and the median, pooled
over the pairs. The benchmark's precision columns (P@5e-4, P@1e-4) count a match as right up to a
few pixels; this tells sub-pixel quality apart.
"""

from __future__ import annotations

import argparse

import numpy as np

from affineformer.evaluation.metrics import symmetric_epipolar_distance
from affineformer.evaluation.real import RealPose
from affineformer.methods import build_method

THRESHOLDS_PX = (0.5, 1.0, 2.0, 4.0)


def epipolar_px(pair, keypoints0: np.ndarray, keypoints1: np.ndarray) -> np.ndarray:
    """``(N,)`` distance (px of the shown images) of each match to the true epipolar geometry."""
    e0, e1 = pair.to_eval_frame(keypoints0, keypoints1)
    d = symmetric_epipolar_distance(e0, e1, pair.K0, pair.K1, pair.T_0to1)
    focal = 0.5 * (pair.K0[0, 0] / pair.scale0.mean() + pair.K1[0, 0] / pair.scale1.mean())
    return np.sqrt(d / 2.0) * focal


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--split", default="val", choices=("val", "test"))
    ap.add_argument("--methods", default="affineformer,sift")
    ap.add_argument("--weights", default="default", help="AffineFormer weights (default: the shipped file)")
    args = ap.parse_args(argv)
    names = args.methods.split(",")
    methods = [build_method(n, weights=args.weights) for n in names]
    bench = RealPose(split=args.split, nonoverlap=False)
    dist: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for pair in bench:
        for name, method in zip(names, methods, strict=True):
            k0, k1, _ = method.match(pair.image0, pair.image1)
            if len(k0):
                dist[name].append(epipolar_px(pair, np.asarray(k0, np.float64), np.asarray(k1, np.float64)))
    print(f"real-{args.split}: {len(bench)} pairs, distance of the matches to the true epipolar lines")
    heads = "".join(f"{f'<{t:g}px':>9s}" for t in THRESHOLDS_PX)
    print(f"{'method':18s}{'matches':>9s}{heads}{'median':>9s}")
    for name in names:
        px = np.concatenate(dist[name]) if dist[name] else np.zeros(0)
        shares = "".join(f"{100 * np.mean(px < t) if px.size else 0.0:9.1f}" for t in THRESHOLDS_PX)
        median = f"{np.median(px):9.2f}" if px.size else f"{'-':>9s}"
        print(f"{name:18s}{px.size:9d}{shares}{median}")


if __name__ == "__main__":
    main()
