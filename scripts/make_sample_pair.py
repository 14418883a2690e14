#!/usr/bin/env python3
"""Make the README demo pair src/affineformer/assets/sample{0,1}.jpg and its ground truth.

The pair is two virtual pinhole views of ONE held-out photograph (see
``affineformer.data.photos.split.PINNED_HELDOUT``): the photo is treated as taken by a
pinhole camera with a 60-degree horizontal field of view, and two cameras sharing its centre
but rotated differently (yaw, pitch, roll) and with different focal lengths re-project it.
A rotating camera is a real two-view geometry whose pixel mapping is exactly a homography,

    x1 ~ K1 R1 R0^T K0^-1 x0,

so ``sample_H_0to1.txt`` is the exact ground truth (pixel convention of docs/conventions.md:
centre of pixel (0, 0) at (0, 0)), up to interpolation and JPEG error. The script then checks it
numerically: it warps the saved sample0.jpg with cv2.warpPerspective and compares it with the
saved sample1.jpg on the overlap, next to the same comparison with the homography shifted by
one and two pixels.

Usage::

    python scripts/fetch_training_photos.py --cache CACHE      # once
    python scripts/make_sample_pair.py --cache CACHE [--out src/affineformer/assets]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

import cv2
import numpy as np

SOURCE_FILE = "photos/lomiri-wallpapers-16.04/life_by_Aitzol_Berasategi.jpg"
SOURCE_HFOV_DEG = 60.0  # assumed; the photo carries no EXIF focal length
SIZE = (640, 480)  # (width, height) of each view
# (yaw, pitch, roll) in degrees and focal length relative to the source, per view.
VIEW0 = dict(yaw=-6.0, pitch=3.0, roll=0.0, zoom=1.0)
VIEW1 = dict(yaw=3.0, pitch=-1.0, roll=12.0, zoom=1.3)
JPEG_QUALITY = 88


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """World-to-camera rotation: yaw about y (right = positive), pitch about x, roll about z."""
    y, p, r = np.deg2rad([yaw, pitch, roll])
    ry = np.array([[np.cos(y), 0, -np.sin(y)], [0, 1, 0], [np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), np.sin(p)], [0, -np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), np.sin(r), 0], [-np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return rz @ rx @ ry


def intrinsics(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])


def apply_h(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.c_[pts, np.ones(len(pts))] @ h.T
    return q[:, :2] / q[:, 2:]


def photometric_check(img0: np.ndarray, img1: np.ndarray, h01: np.ndarray) -> dict:
    w, h = img1.shape[1], img1.shape[0]
    g0 = cv2.cvtColor(img0, cv2.COLOR_BGR2GRAY).astype(np.float32)
    g1 = cv2.cvtColor(img1, cv2.COLOR_BGR2GRAY).astype(np.float32)
    warped = cv2.warpPerspective(g0, h01, (w, h), flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(np.ones_like(g0), h01, (w, h), flags=cv2.INTER_NEAREST)
    valid = cv2.erode(valid, np.ones((5, 5), np.uint8)) > 0.5
    d = warped[valid] - g1[valid]
    a, b = warped[valid] - warped[valid].mean(), g1[valid] - g1[valid].mean()
    return {
        "overlap_fraction_of_sample1": round(float(valid.mean()), 4),
        "mean_abs_diff": round(float(np.abs(d).mean()), 3),
        "rmse": round(float(np.sqrt((d * d).mean())), 3),
        "ncc": round(float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum())), 5),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/affineformer/photos"))
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "src",
                                                   "affineformer", "assets"))
    ap.add_argument("--check-only", action="store_true",
                    help="only verify the existing files in --out")
    args = ap.parse_args(argv)
    out = os.path.abspath(args.out)

    if not args.check_only:
        with open(os.path.join(args.cache, "manifest.json")) as f:
            manifest = json.load(f)
        entry = next((e for e in manifest["files"] if e["file"] == SOURCE_FILE), None)
        if entry is None:
            raise SystemExit(f"{SOURCE_FILE} not in the manifest: run fetch_training_photos.py")
        if entry["split"] != "heldout":
            raise SystemExit(f"{SOURCE_FILE} is in split {entry['split']!r}, must be held out")
        src_path = os.path.join(args.cache, SOURCE_FILE)
        with open(src_path, "rb") as f:
            data = f.read()
        if hashlib.sha256(data).hexdigest() != entry["sha256"]:
            raise SystemExit(f"{src_path}: sha256 differs from the manifest")
        src = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        hs, ws = src.shape[:2]
        fs = (ws / 2) / np.tan(np.deg2rad(SOURCE_HFOV_DEG) / 2)
        ks = intrinsics(fs, ws, hs)
        views, mats = [], []
        for v in (VIEW0, VIEW1):
            k = intrinsics(fs * v["zoom"], *SIZE)
            r = rotation(v["yaw"], v["pitch"], v["roll"])
            m = k @ r @ np.linalg.inv(ks)  # source pixel -> view pixel
            corners = np.array([[0, 0], [SIZE[0] - 1, 0], [SIZE[0] - 1, SIZE[1] - 1],
                                [0, SIZE[1] - 1]], float)
            back = apply_h(np.linalg.inv(m), corners)
            if back.min() < 2 or (back[:, 0] > ws - 3).any() or (back[:, 1] > hs - 3).any():
                raise SystemExit(f"view {v} leaves the source photo: corners at {back.round(1)}")
            views.append(cv2.warpPerspective(src, m, SIZE, flags=cv2.INTER_CUBIC,
                                             borderMode=cv2.BORDER_REFLECT))
            mats.append((k, r))
        (k0, r0), (k1, r1) = mats
        h01 = k1 @ r1 @ r0.T @ np.linalg.inv(k0)
        h01 /= h01[2, 2]
        os.makedirs(out, exist_ok=True)
        for i, v in enumerate(views):
            ok, buf = cv2.imencode(".jpg", v, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY,
                                               cv2.IMWRITE_JPEG_OPTIMIZE, 1])
            assert ok
            with open(os.path.join(out, f"sample{i}.jpg"), "wb") as f:
                f.write(buf.tobytes())
        header = ("H_0to1: maps sample0.jpg pixels to sample1.jpg pixels, x1 ~ H @ [x0, y0, 1];\n"
                  "pixel convention: centre of pixel (0, 0) at (0, 0) (docs/conventions.md).\n"
                  "Exact for the virtual rotating camera (scripts/make_sample_pair.py).")
        np.savetxt(os.path.join(out, "sample_H_0to1.txt"), h01, fmt="%.12e", header=header)
        sizes = [os.path.getsize(os.path.join(out, f"sample{i}.jpg")) for i in (0, 1)]
        print(f"wrote {out}: sample0.jpg {sizes[0]} B, sample1.jpg {sizes[1]} B, "
              f"total {sum(sizes)} B")

    img0 = cv2.imread(os.path.join(out, "sample0.jpg"))
    img1 = cv2.imread(os.path.join(out, "sample1.jpg"))
    h01 = np.loadtxt(os.path.join(out, "sample_H_0to1.txt"))
    report = {"H": photometric_check(img0, img1, h01)}
    for dx in (1.0, 2.0):
        t = np.array([[1, 0, dx], [0, 1, 0], [0, 0, 1.0]])
        report[f"H shifted {dx:g} px"] = photometric_check(img0, img1, t @ h01)
    report["identity"] = photometric_check(img0, img1, np.eye(3))
    # Sub-pixel check of the pixel convention: the best extra shift of H should be ~(0, 0).
    offs = np.arange(-0.5, 0.51, 0.25)
    grid = {(dx, dy): photometric_check(img0, img1, np.array([[1, 0, dx], [0, 1, dy], [0, 0, 1.0]])
                                        @ h01)["mean_abs_diff"] for dx in offs for dy in offs}
    best = min(grid, key=grid.get)
    report["best extra shift (dx, dy) px on a 0.25 px grid"] = [float(best[0]), float(best[1])]
    print(json.dumps(report, indent=1))
    good = report["H"]
    if not (good["ncc"] > 0.97 and good["mean_abs_diff"] < report["H shifted 1 px"]["mean_abs_diff"]
            and max(abs(best[0]), abs(best[1])) <= 0.25):
        print("FAILED: the homography does not explain sample1", file=sys.stderr)
        return 1
    print("OK: warping sample0 with sample_H_0to1 reproduces sample1 on the overlap")
    return 0


if __name__ == "__main__":
    sys.exit(main())
