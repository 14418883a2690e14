#!/usr/bin/env python3
"""How much of an SfM-benchmark model's pose error its focal length explains (docs/design.md "What
the SfM benchmark's outdoor deficit is: the focal length").

    SEQ=plaza_s150004_640x480_n40_ss2_5e9cf6fb56
    python scripts/sfm_focal_drift.py runs/sfm40i-rp/work/$SEQ/affineformer \\
        ~/.cache/affineformer/sfm/$SEQ/gt.json --cut 3,6

For the model ``RUN/sparse/0`` of an ``affineformer eval sfm`` work folder and the sequence's
``gt.json``, prints pairwise AUC@5 / @10 and the focal length: as it is; bundle-adjusted with the
camera set to the true focal length (radial term 0) and the intrinsics fixed; the same, freed again;
and, for each ``--cut`` angle, after deleting every 3D point whose widest triangulation angle is
below it (free intrinsics). Also the pairwise error's median by frame gap. With ``--scene
FAMILY:SEED`` (the rendered sequence's family and stream), also after deleting every track with an
observation on the sky, and every track with an observation farther than each ``--gt-cut`` (px) from
the exact projection of the surface point seen through its first observation (occlusion is not
checked, so a track on an occluded surface counts as wrong). Nothing is written.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="an eval sfm work folder of one method (holds sparse/0)")
    ap.add_argument("gt", help="the sequence's gt.json")
    ap.add_argument("--cut", default="", help="comma-separated triangulation angles (degrees)")
    ap.add_argument("--scene", default=None, metavar="FAMILY:SEED", help="the rendered scene (track checks)")
    ap.add_argument("--gt-cut", default="2,1", help="with --scene: comma-separated track error bounds (px)")
    args = ap.parse_args(argv)

    from affineformer.evaluation import sfm
    from affineformer.sfm.database import import_pycolmap
    from affineformer.sfm.refine import adjustment_options

    pycolmap = import_pycolmap()
    loaded = load_run(args.run, args.gt)
    if loaded is None:
        return 2
    model, doc, gt = loaded
    true_focal = float(doc["K"][0][0])

    def report(rec, tag: str) -> None:
        print(pose_line(rec, gt, tag))

    def adjust(rec, intrinsics: bool) -> None:
        options = adjustment_options(fixed_intrinsics=not intrinsics)
        pycolmap.bundle_adjustment(rec, options)

    rec = pycolmap.Reconstruction(str(model))
    print(f"true focal length {true_focal:.1f} px; camera {next(iter(rec.cameras.values())).params.round(4)}")
    report(rec, "as mapped")
    poses, _ = sfm.reconstruction_poses(rec)
    gaps: dict[int, list[float]] = {}
    names = sorted(gt)
    for row in sfm.pairwise_errors(gt, poses):
        gaps.setdefault(names.index(row["pair"][1]) - names.index(row["pair"][0]), []).append(row["error"])
    shown = (1, 2, 5, 10, 20, 30, len(names) - 1)
    print("median pair error (degrees) by frame gap: " + ", ".join(
        f"{g}: {np.median(v):.2f}" for g, v in sorted(gaps.items()) if g in shown))

    fixed = pycolmap.Reconstruction(str(model))
    camera = next(iter(fixed.cameras.values()))
    params = camera.params.copy()
    params[0] = true_focal
    params[3:] = 0.0
    camera.params = params
    adjust(fixed, intrinsics=False)
    report(fixed, "true focal, intrinsics fixed")
    adjust(fixed, intrinsics=True)
    report(fixed, "the same, freed again")

    if args.cut:
        rec = pycolmap.Reconstruction(str(model))
        centres = {i: im.projection_center() for i, im in rec.images.items()}
        widest = {}
        for pid, point in rec.points3D.items():
            rays = np.array([centres[e.image_id] - point.xyz for e in point.track.elements])
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
            widest[pid] = float(np.degrees(np.arccos(np.clip((rays @ rays.T).min(), -1.0, 1.0))))
        for cut in (float(c) for c in args.cut.split(",")):
            rec = pycolmap.Reconstruction(str(model))
            for pid, angle in widest.items():
                if angle < cut:
                    rec.delete_point3D(pid)
            adjust(rec, intrinsics=True)
            report(rec, f"points below {cut:g} degrees deleted")
    if args.scene:
        family, _, seed = args.scene.partition(":")
        worst = track_errors(str(model), family, int(seed), len(gt), doc["names"])
        sky = {pid for pid, w in worst.items() if not np.isfinite(w)}
        finite = np.array([w for w in worst.values() if np.isfinite(w)])
        print(f"{len(sky)} of {len(worst)} tracks have an observation on the sky; the others' largest error "
              f"against the scene: median {np.median(finite):.2f} px, "
              f"90th percentile {np.percentile(finite, 90):.2f}")
        cuts = [("on the sky", sky)] + [
            (f"off by more than {c:g} px", {pid for pid, w in worst.items() if w > c})
            for c in (float(v) for v in args.gt_cut.split(","))
        ]
        for tag, drop in cuts:
            rec = pycolmap.Reconstruction(str(model))
            for pid in drop:
                rec.delete_point3D(pid)
            adjust(rec, intrinsics=True)
            report(rec, f"tracks {tag} deleted")
    return 0


def load_run(run: str, gt_file: str) -> tuple[Path, dict, dict] | None:
    """``RUN/sparse/0``, the sequence's ``gt.json`` and its poses by name; None (after a one-line
    error) when the model is missing. Shared with ``sfm_final_filter.py``."""
    model = Path(run) / "sparse" / "0"
    if not model.is_dir():
        print(f"error: no model at {model}", file=sys.stderr)
        return None
    doc = json.loads(Path(gt_file).expanduser().read_text())
    return model, doc, {n: np.array(T) for n, T in zip(doc["names"], doc["T_cw"], strict=True)}


def pose_line(rec, gt: dict, tag: str) -> str:
    """One line of a model's pairwise AUC@5 / @10 against ``gt``, its focal length, points and mean
    reprojection error."""
    from affineformer.evaluation import sfm

    poses, stats = sfm.reconstruction_poses(rec)
    s = sfm.summarize(sfm.pairwise_errors(gt, poses), len(poses), len(gt))
    return (f"{tag:<34} AUC@5 {s['auc@5']:6.2f}  @10 {s['auc@10']:6.2f}  focal {stats['focal']:7.1f} px  "
            f"points {stats['points']:6d}  reprojection {stats['reprojection_error']:.3f} px")


def track_errors(model: str, family: str, seed: int, n_frames: int, names: list[str]) -> dict[int, float]:
    """Each 3D point's largest observation error (px) against the rendered scene: the surface point
    through its first observation, projected into every observing view; ``inf`` where an observation
    sees the sky."""
    from affineformer.data.synthetic import cast_pixels
    from affineformer.evaluation import sfm
    from affineformer.sfm.database import COLMAP_OFFSET, import_pycolmap

    pycolmap = import_pycolmap()
    rec = pycolmap.Reconstruction(model)
    width, height = next(iter(rec.cameras.values())).width, next(iter(rec.cameras.values())).height
    scene, _, K, T = sfm.sequence_setup(family, seed, n_frames, (width, height))
    frame = {name: T[k] for k, name in enumerate(names)}
    by_image: dict[int, list[tuple[int, int]]] = {}
    for pid, point in rec.points3D.items():
        for e in point.track.elements:
            by_image.setdefault(e.image_id, []).append((pid, e.point2D_idx))
    depth = {}  # (point, image) -> the scene's depth through that observation (0: sky)
    for image_id, obs in by_image.items():
        image = rec.images[image_id]
        xy = np.array([image.points2D[k].xy for _, k in obs]) - COLMAP_OFFSET
        hit = cast_pixels(scene, K, frame[image.name], xy)["depth"]
        depth.update({(pid, image_id): d for (pid, _), d in zip(obs, hit, strict=True)})
    worst = {}
    for pid, point in rec.points3D.items():
        if any(depth[(pid, e.image_id)] <= 0 for e in point.track.elements):
            worst[pid] = float("inf")
            continue
        e0 = point.track.elements[0]
        p = rec.images[e0.image_id].points2D[e0.point2D_idx].xy - COLMAP_OFFSET
        T0 = frame[rec.images[e0.image_id].name]
        Xc = np.linalg.inv(K) @ np.array([p[0], p[1], 1.0]) * depth[(pid, e0.image_id)]
        X = T0[:3, :3].T @ (Xc - T0[:3, 3])
        err = 0.0
        for e in point.track.elements:
            Tk = frame[rec.images[e.image_id].name]
            q = K @ (Tk[:3, :3] @ X + Tk[:3, 3])
            seen = rec.images[e.image_id].points2D[e.point2D_idx].xy - COLMAP_OFFSET
            err = max(err, float(np.linalg.norm(q[:2] / q[2] - seen)))
        worst[pid] = err
    return worst


if __name__ == "__main__":
    raise SystemExit(main())
