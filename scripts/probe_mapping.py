#!/usr/bin/env python3
"""Where the incremental mapping of ``reconstruct`` spends its time, and what mapper options change it
(a diagnosis for issue 19's time bar; nothing here is a default).

    python scripts/probe_mapping.py --run RUN_DIR [--variant NAME:key=value,...] [--threads 1]
        [--sequence SEQ_DIR] [--output results.json]

``RUN_DIR`` is a ``reconstruct`` output (its ``database.db``; the images are read from ``--images`` or
``--sequence``'s ``frames``). Every variant maps that database with ``reconstruct``'s mapping options
(``sfm.database.mapping_options`` with reconstruct's defaults) plus its own settings, in a child process
whose COLMAP log (INFO) is parsed: the seconds spent searching for the initial pair, in the global
bundle adjustments, and in all; registered images, 3D points and the shared focal length of the largest
model; with ``--sequence`` (a rendered sequence folder with ``gt.json``) also the pairwise AUC@5 of the
mapped model, before any refinement. Keys: ``init_angle`` (the initial pair's triangulation-angle bound,
COLMAP's 16), ``local_refinements`` (``ba_local_max_refinements``, COLMAP's 2), ``local_images``
(``mapper.ba_local_num_images``, 6), ``local_iterations`` and ``global_iterations`` (Ceres' caps, -1:
COLMAP's), ``growth`` (``--global-ba-growth``).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from datetime import datetime
from pathlib import Path

KEYS = {"init_angle", "local_refinements", "local_images", "local_iterations", "global_iterations", "growth"}
STAMP = re.compile(r"^I\d{8} (\d\d:\d\d:\d\d\.\d+)")


def parse_variant(text: str) -> tuple[str, dict[str, float]]:
    """``"name:key=value,..."`` -> (name, settings); ``"name"`` alone: no settings."""
    name, _, rest = text.partition(":")
    settings = {}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq or key not in KEYS:
            raise SystemExit(f"error: variant setting {item!r}: want key=value, key one of {sorted(KEYS)}")
        settings[key] = float(value)
    return name, settings


def log_seconds(lines: list[str]) -> dict[str, float]:
    """The seconds of the initial pair's search, of the global bundle adjustments (each from its log
    line to the next line) and of the whole log, from COLMAP's INFO lines."""
    stamps = []
    for line in lines:
        m = STAMP.match(line)
        if m:
            stamps.append((datetime.strptime(m.group(1), "%H:%M:%S.%f"), line))
    if not stamps:
        return {}
    out = {"init_search": 0.0, "global_ba": 0.0, "global_ba_count": 0,
           "total": (stamps[-1][0] - stamps[0][0]).total_seconds()}
    first = next((t for t, line in stamps if "Finding good initial image pair" in line), None)
    found = next((t for t, line in stamps if "Registering initial image pair" in line), None)
    if first is not None and found is not None:
        out["init_search"] = (found - first).total_seconds()
    for (t, line), (t_next, _) in zip(stamps, stamps[1:], strict=False):
        if "Global bundle adjustment" in line:
            out["global_ba"] += (t_next - t).total_seconds()
            out["global_ba_count"] += 1
    return out


CHILD = r"""
import json, sys
from affineformer.commands import reconstruct as r
from affineformer.sfm import database as d
import pycolmap
db, images, out, threads = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
settings = json.loads(sys.argv[5])
o = d.mapping_options(r.MAX_ERROR, settings.get("growth", r.GLOBAL_BA_GROWTH),
                      settings.get("init_angle", r.INIT_ANGLE), False, r.GLOBAL_BA_REFINEMENTS,
                      r.BA_TOLERANCE, int(settings.get("local_refinements", r.LOCAL_BA_REFINEMENTS)))
if "local_images" in settings: o.mapper.ba_local_num_images = int(settings["local_images"])
if "local_iterations" in settings: o.ba_local_max_num_iterations = int(settings["local_iterations"])
if "global_iterations" in settings: o.ba_global_max_num_iterations = int(settings["global_iterations"])
o.num_threads = threads
o.min_model_size = 10
pycolmap.logging.minloglevel = 0
pycolmap.logging.logtostderr = True
models = pycolmap.incremental_mapping(db, images, out, o)
best = max(models.values(), key=lambda m: (m.num_reg_images(), m.num_points3D()))
best.write(out)
cam = next(iter(best.cameras.values()))
print(json.dumps({"registered": best.num_reg_images(), "points": best.num_points3D(),
                  "focal": float(cam.mean_focal_length())}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="a reconstruct output folder (its database.db)")
    ap.add_argument("--images", default=None, help="the images (default: --sequence's frames)")
    ap.add_argument("--sequence", default=None, help="a rendered sequence folder (frames/, gt.json)")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME[:key=value,...]")
    ap.add_argument("--threads", type=int, default=1, help="COLMAP's threads (the benchmark's: 1)")
    ap.add_argument("--output", default=None)
    args = ap.parse_args(argv)
    if args.images is None and args.sequence is None:
        raise SystemExit("error: give --images or --sequence")
    images = Path(args.images or Path(args.sequence) / "frames")
    variants = [parse_variant(v) for v in (args.variant or ["defaults"])]
    results = {}
    for name, settings in variants:
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [sys.executable, "-c", CHILD, str(Path(args.run) / "database.db"), str(images), tmp,
                   str(args.threads), json.dumps(settings)]
            t0 = datetime.now()
            proc = subprocess.run(cmd, capture_output=True, text=True)
            wall = (datetime.now() - t0).total_seconds()
            if proc.returncode != 0:
                print(f"{name}: mapping failed: {proc.stderr.strip().splitlines()[-1:]}")
                continue
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            row |= log_seconds(proc.stderr.splitlines()) | {"wall": wall, "settings": settings}
            if args.sequence is not None:
                import numpy as np

                from affineformer.evaluation import sfm

                doc = json.loads((Path(args.sequence) / "gt.json").read_text())
                gt = dict(zip(doc["names"], np.array(doc["T_cw"]), strict=True))
                poses, _ = sfm.reconstruction_poses(Path(tmp))
                row["auc@5"] = sfm.summarize(sfm.pairwise_errors(gt, poses), len(set(poses) & set(gt)),
                                             len(gt))["auc@5"]
        results[name] = row
        auc = f"  AUC@5 (mapped) {row['auc@5']:.2f}" if "auc@5" in row else ""
        print(f"{name:22s} wall {row['wall']:6.1f} s  init search {row.get('init_search', 0):5.1f}  global "
              f"BA {row.get('global_ba', 0):5.1f} ({row.get('global_ba_count', 0)})  registered "
              f"{row['registered']}  points {row['points']}  focal {row['focal']:.1f}{auc}", flush=True)
    if args.output:
        Path(args.output).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
