#!/usr/bin/env python3
"""Which per-observation signal finds the wrong observations of an SfM-benchmark model (issue 19,
docs/design.md "What the SfM benchmark's outdoor deficit is"). A diagnosis on development sequences:
nothing is written.

    SEQ=plaza_s783_640x480_n40_ss2_5e9cf6fb56
    python scripts/sfm_observation_signals.py runs/dev-plaza-783/work/$SEQ/affineformer \\
        ~/.cache/affineformer/sfm/$SEQ --scene plaza:783

Each observation of the final model ``RUN/sparse/0`` gets a ground-truth error: the track's
reference observation (smallest reprojection error) is cast into the rendered scene, and that surface
point, projected into the observation's view, is compared with the observation (``inf`` where the
reference sees the sky, or where the point is hidden in that view by a nearer surface). Signals,
each computed without the ground truth:

- ``reprojection``: the model's reprojection error;
- ``cycle``: the refiner's round trip, reference -> view (from the observation) -> reference (from the
  reference point): how far it lands from the reference point;
- ``depth_step``: the largest relative depth difference to the model's other points observed within
  ``--radius`` pixels in the same view (an occlusion edge, where a track can follow a T-junction);
- ``angle``: the track's widest triangulation angle (degrees; small is suspect).

For each signal and bound, the share of wrong (> 1 px) and of right observations it flags, and the
pose AUC after deleting the flagged observations and bundle adjustment.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def gt_errors(rec, family: str, seed: int, names: list[str], tracks) -> dict[tuple[int, int], float]:
    """(image id, point2D idx) -> ground-truth error (px) of each observation against its track's
    reference observation's surface point (``inf``: the reference on the sky or the point occluded)."""
    from affineformer.data.synthetic import cast_pixels
    from affineformer.evaluation import sfm
    from affineformer.sfm.database import COLMAP_OFFSET

    cam = next(iter(rec.cameras.values()))
    scene, _, K, T = sfm.sequence_setup(family, seed, len(names), (cam.width, cam.height))
    frame = {name: T[k] for k, name in enumerate(names)}
    # the surface point of every reference observation, cast per image
    refs: dict[int, list[int]] = {}
    for pid, t in tracks.items():
        refs.setdefault(t[0][0], []).append(pid)
    X = {}
    for iid, pids in refs.items():
        im = rec.images[iid]
        xy = np.array([im.points2D[tracks[p][0][1]].xy for p in pids]) - COLMAP_OFFSET
        hit = cast_pixels(scene, K, frame[im.name], xy)["depth"]
        Tc = frame[im.name]
        rays = np.linalg.inv(K) @ np.c_[xy, np.ones(len(xy))].T * hit
        world = (Tc[:3, :3].T @ (rays - Tc[:3, 3:])).T
        for p, d, w in zip(pids, hit, world, strict=True):
            X[p] = w if d > 0 else None
    errors = {}
    by_view: dict[int, list[tuple[int, int]]] = {}
    for pid, t in tracks.items():
        for iid, idx in t:
            by_view.setdefault(iid, []).append((pid, idx))
    for iid, obs in by_view.items():
        im = rec.images[iid]
        Tc = frame[im.name]
        seen = np.array([im.points2D[idx].xy for _, idx in obs]) - COLMAP_OFFSET
        good = np.array([X[p] is not None for p, _ in obs])
        W = np.array([X[p] if X[p] is not None else np.zeros(3) for p, _ in obs])
        local = W @ Tc[:3, :3].T + Tc[:3, 3]
        q = local @ K.T
        uv = q[:, :2] / np.where(np.abs(q[:, 2:]) > 1e-9, q[:, 2:], 1.0)
        # occlusion: the scene's depth through the projection must be the point's own
        hit = cast_pixels(scene, K, Tc, uv)["depth"]
        visible = good & (local[:, 2] > 0) & (hit > 0) & (hit > local[:, 2] * (1 - 1e-3))
        err = np.where(visible, np.linalg.norm(uv - seen, axis=1), np.inf)
        errors.update({(iid, idx): float(e) for (_, idx), e in zip(obs, err, strict=True)})
    return errors


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="an eval sfm work folder of one method (holds sparse/0)")
    ap.add_argument("sequence", help="the rendered sequence's folder (gt.json, frames/)")
    ap.add_argument("--scene", required=True, metavar="FAMILY:SEED")
    ap.add_argument("--radius", type=float, default=8.0)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--no-cycle", action="store_true", help="skip the refiner's round trip (slow)")
    ap.add_argument("--dump", default=None, help="write every observation's signals to this .npz")
    args = ap.parse_args(argv)

    from affineformer.evaluation import sfm
    from affineformer.sfm.database import import_pycolmap
    from affineformer.sfm.refine import adjustment_options, project, track_table

    pycolmap = import_pycolmap()
    model = Path(args.run) / "sparse" / "0"
    seq = Path(args.sequence).expanduser()
    doc = json.loads((seq / "gt.json").read_text())
    gt = {n: np.array(T) for n, T in zip(doc["names"], doc["T_cw"], strict=True)}
    rec = pycolmap.Reconstruction(str(model))
    tracks = track_table(rec)
    family, _, seed = args.scene.partition(":")
    errors = gt_errors(rec, family, int(seed), doc["names"], tracks)
    keys = [o for t in tracks.values() for o in t[1:]]  # the non-reference observations
    ref_of = {o: t[0] for t in tracks.values() for o in t[1:]}
    pid_of = {o: pid for pid, t in tracks.items() for o in t}
    err = np.array([errors[o] for o in keys])
    print(f"{len(tracks)} tracks, {len(keys)} non-reference observations; ground-truth error: "
          f"median {np.median(err[np.isfinite(err)]):.2f} px, > 1 px {np.mean(err > 1):.1%}, "
          f"> 2 px {np.mean(err > 2):.1%}, unseen (sky or occluded) {np.mean(~np.isfinite(err)):.1%}")

    signals: dict[str, np.ndarray] = {}
    # reprojection error, and each observation's depth in its view
    reproj, depth = {}, {}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        idxs = [int(i) for i in im.get_observation_point2D_idxs()]
        pts = np.array([rec.points3D[im.points2D[i].point3D_id].xyz for i in idxs])
        proj, z = project(rec, iid, pts)
        xy = np.array([im.points2D[i].xy for i in idxs])
        for i, e, d in zip(idxs, np.linalg.norm(proj - xy, axis=1), z, strict=True):
            reproj[(iid, i)], depth[(iid, i)] = float(e), float(d)
    signals["reprojection"] = np.array([reproj[o] for o in keys])
    # depth step to the neighbours in the same view
    from scipy.spatial import cKDTree

    step = {}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        idxs = [int(i) for i in im.get_observation_point2D_idxs()]
        xy = np.array([im.points2D[i].xy for i in idxs])
        z = np.array([depth[(iid, i)] for i in idxs])
        tree = cKDTree(xy)
        for k, nb in enumerate(tree.query_ball_point(xy, args.radius)):
            d = z[nb]
            step[(iid, idxs[k])] = float(np.max(np.abs(np.log(np.maximum(d, 1e-6) / max(z[k], 1e-6)))))
    signals["depth_step"] = np.array([step[o] for o in keys])
    # widest triangulation angle of the track
    centres = {i: np.asarray(rec.images[i].projection_center()) for i in rec.reg_image_ids()}
    widest = {}
    for pid, t in tracks.items():
        rays = np.array([centres[iid] - rec.points3D[pid].xyz for iid, _ in t])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        widest[pid] = float(np.degrees(np.arccos(np.clip((rays @ rays.T).min(), -1, 1))))
    signals["angle"] = -np.array([widest[pid_of[o]] for o in keys])  # larger = more suspect
    if not args.no_cycle:
        signals["cycle"] = cycle_errors(rec, seq / "frames", keys, ref_of, args.weights)

    def auc_after(drop) -> tuple[float, float]:
        r = pycolmap.Reconstruction(str(model))
        for iid, idx in drop:
            pid = r.images[iid].points2D[idx].point3D_id
            if r.exists_point3D(pid):
                r.delete_observation(iid, idx)
        pycolmap.bundle_adjustment(r, adjustment_options())
        poses, stats = sfm.reconstruction_poses(r)
        s = sfm.summarize(sfm.pairwise_errors(gt, poses), len(poses), len(gt))
        return s["auc@5"], stats["focal"]

    base = auc_after([])
    print(f"as mapped + one bundle adjustment: AUC@5 {base[0]:.2f}, focal {base[1]:.1f} "
          f"(true {doc['K'][0][0]:.1f})")
    wrong = err > 1.0
    a, f = auc_after([o for o, w in zip(keys, wrong, strict=True) if w])
    print(f"oracle, observations > 1 px deleted ({wrong.mean():.1%}): AUC@5 {a:.2f}, focal {f:.1f}")
    for name, s in signals.items():
        order = np.argsort(-s)
        for share in (0.01, 0.03, 0.1):
            flagged = np.zeros(len(s), bool)
            flagged[order[: int(share * len(s))]] = True
            a, f = auc_after([o for o, g in zip(keys, flagged, strict=True) if g])
            print(f"{name:<13} top {share:4.0%} (>= {s[order[int(share * len(s))]]:.3g}): flags "
                  f"{np.mean(flagged[wrong]):5.1%} of wrong, {np.mean(flagged[~wrong]):5.1%} of right, "
                  f"precision {np.mean(wrong[flagged]):5.1%}; AUC@5 {a:.2f}, focal {f:.1f}")
    if args.dump:
        np.savez(args.dump, err=err, **signals)
    return 0


def cycle_errors(rec, image_dir: Path, keys, ref_of, weights) -> np.ndarray:
    """The refiner's round trip for every observation in ``keys``: reference -> view from the
    observation, then back to the reference from the reference point; pixels from the reference."""
    import torch

    from affineformer.inference.matcher import Matcher
    from affineformer.io import network_to_original
    from affineformer.runtime import autocast
    from affineformer.sfm.database import COLMAP_OFFSET
    from affineformer.sfm.refine import fine_map, refine_to_reference

    matcher = Matcher(variant="light", weights=weights or "default")
    model = matcher.model
    names = {iid: rec.images[iid].name for iid in rec.reg_image_ids()}
    loaded = {iid: matcher.load(image_dir / n, n) for iid, n in names.items()}
    maps = {}

    def fmap(iid):
        if iid not in maps:
            maps[iid] = fine_map(model, loaded[iid].image, matcher.device, matcher.precision).float()
        return maps[iid]

    def to_net(iid, xy):
        s = np.asarray(loaded[iid].scale, np.float64)
        return (np.asarray(xy, np.float64) - COLMAP_OFFSET + 0.5) / s - 0.5

    def refined(a, b, xa, xb):
        with torch.inference_mode(), autocast(matcher.precision, matcher.device):
            new = refine_to_reference(model, fmap(a), fmap(b), to_net(a, xa), to_net(b, xb)).float().numpy()
        return network_to_original(new, loaded[b].scale).astype(np.float64) + COLMAP_OFFSET

    groups: dict[tuple[int, int], list[int]] = {}
    for k, o in enumerate(keys):
        groups.setdefault((ref_of[o][0], o[0]), []).append(k)
    out = np.zeros(len(keys))
    for (ref, iid), ks in sorted(groups.items()):
        ref_xy = np.array([rec.images[ref].points2D[ref_of[keys[k]][1]].xy for k in ks])
        xy = np.array([rec.images[iid].points2D[keys[k][1]].xy for k in ks])
        fwd = refined(ref, iid, ref_xy, xy)
        back = refined(iid, ref, fwd, ref_xy)
        out[ks] = np.linalg.norm(back - ref_xy, axis=1)
    return out


if __name__ == "__main__":
    sys.exit(main())
