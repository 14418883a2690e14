"""Match the bundled sample pair and score the matches against its known homography.

    python scripts/sample_pair_accuracy.py [--weights default|none|PATH] [--variant light] [--prewarp MODE]

Prints the number of matches, how many lie within 1 / 3 / 5 px of the ground truth
(``src/affineformer/assets/sample_H_0to1.txt``) and the mean corner error of the RANSAC homography,
for AffineFormer and OpenCV SIFT side by side.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ASSETS = Path(__file__).resolve().parents[1] / "src" / "affineformer" / "assets"


def score(k0: np.ndarray, k1: np.ndarray, H: np.ndarray, w: int, h: int) -> dict:
    from affineformer import ransac
    from affineformer.evaluation.metrics import corner_error
    from affineformer.geometry import homography_transfer_error

    err = homography_transfer_error(H, k0, k1)
    fit = ransac.fit(k0, k1, "homography", 3.0, 0.99999)
    out = {"matches": len(k0), "corner_error_px": corner_error(None if fit is None else fit.matrix, H, w, h)}
    out.update({f"ok@{t}px": int(np.sum(err < t)) for t in (1, 3, 5)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default="default")
    ap.add_argument("--variant", default="light")
    ap.add_argument("--prewarp", default=None, help="AffineFormer's prewarp mode (default: the weights')")
    args = ap.parse_args(argv)
    from affineformer import Matcher
    from affineformer.methods import build_method

    H = np.loadtxt(ASSETS / "sample_H_0to1.txt")
    p0, p1 = ASSETS / "sample0.jpg", ASSETS / "sample1.jpg"
    img0 = cv2.imread(str(p0), cv2.IMREAD_GRAYSCALE)
    h, w = img0.shape
    weights = None if args.weights == "none" else args.weights
    res = Matcher(args.variant, weights=weights, max_size=0, prewarp=args.prewarp).match(p0, p1)
    rows = {f"affineformer-{args.variant}": score(res.keypoints0, res.keypoints1, H, w, h)}
    k0, k1, _ = build_method("sift").match(img0, cv2.imread(str(p1), cv2.IMREAD_GRAYSCALE))
    rows["sift"] = score(np.asarray(k0, np.float64), np.asarray(k1, np.float64), H, w, h)
    for name, r in rows.items():
        print(
            f"{name:>20}: "
            + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items())
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
