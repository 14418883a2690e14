#!/usr/bin/env python3
"""The final filter of ``reconstruct`` (``--final-max-error PX --final-passes N``) at several bounds,
pass by pass, on the final model of an SfM-benchmark run (docs/design.md "SfM defaults", round 13).
Nothing is written.

    SEQ=plaza_s783_640x480_n40_ss2_5e9cf6fb56
    python scripts/sfm_final_filter.py runs/dev-plaza-783/work/$SEQ/affineformer \\
        ~/.cache/affineformer/sfm/$SEQ/gt.json --bounds 0.5,0.3 --passes 5

For each bound, a fresh copy of ``RUN/sparse/0`` is filtered and bundle-adjusted ``--passes`` times
(:func:`affineformer.sfm.refine.filter_and_adjust`, one pass per call: what ``passes=N`` computes
until a pass removes nothing, where it stops); after each pass: pairwise AUC@5 / @10, the focal
length, 3D points, the mean reprojection error, observations removed by that pass and the seconds so
far. With ``--robust KIND:SCALE`` (pycolmap's loss function names, the scale in px: ``cauchy:0.25``)
every bound starts from a copy given one bundle adjustment with that robust loss first (the
refinement's adjustments use the squared loss), reported as its own line (a bound of 0 reports it
alone).
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="an eval sfm work folder of one method (holds sparse/0)")
    ap.add_argument("gt", help="the sequence's gt.json")
    ap.add_argument("--bounds", default="0.5,0.3", help="comma-separated final bounds (px)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--robust", default=None, metavar="KIND:SCALE",
                    help="one robust bundle adjustment before the filter (e.g. cauchy:0.25)")
    args = ap.parse_args(argv)

    from sfm_focal_drift import load_run, pose_line  # this folder: the loader and line of that script

    from affineformer.sfm.database import import_pycolmap
    from affineformer.sfm.refine import filter_and_adjust, robust_adjust

    pycolmap = import_pycolmap()
    pycolmap.logging.minloglevel = 2
    loaded = load_run(args.run, args.gt)
    if loaded is None:
        return 2
    model, doc, gt = loaded
    robust = None
    if args.robust:
        from affineformer.commands.reconstruct import robust_loss

        try:
            robust = robust_loss(args.robust)
        except argparse.ArgumentTypeError as exc:
            print(f"error: --robust: {exc}", file=sys.stderr)
            return 2

    def report(rec, tag: str) -> None:
        print(pose_line(rec, gt, tag), flush=True)

    print(f"true focal length {float(doc['K'][0][0]):.1f} px")
    report(pycolmap.Reconstruction(str(model)), "as mapped (the defaults)")
    for bound in (float(b) for b in args.bounds.split(",")):
        rec = pycolmap.Reconstruction(str(model))
        t = time.perf_counter()
        if robust is not None:
            robust_adjust(rec, *robust, num_threads=1)
            report(rec, f"{args.robust} adjustment, {time.perf_counter() - t:.0f} s")
        for k in range(args.passes if bound > 0 else 0):
            removed = filter_and_adjust(rec, bound)
            report(rec, f"{bound:g} px, pass {k + 1}: -{removed}, {time.perf_counter() - t:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
