"""The ``sfm`` benchmark (``affineformer eval sfm --benchmark synthetic``, issue 19): rendered image
sequences with exact camera poses, reconstructed by ``affineformer reconstruct`` and by COLMAP's own
SIFT pipeline (pycolmap) with the same pairs scheme and camera mode, in one run.

Sequences: one per scene family (:data:`SFM_FAMILIES`, :mod:`affineformer.data.scene_families`)
from stream :data:`SFM_SEED` with the held-out textures, which no training stream uses; ``n_frames``
frames at ``size`` of one pinhole camera orbiting a target on a visible surface by 40-80 degrees in
all, with a slow rise and drift of the aim. Each sequence is rendered once into a cache folder
(``frames/*.png`` and ``gt.json``, keyed by the renderer's source, the seed, the family, the size
and the frame count).

Metrics per sequence and method: registered images, the pairwise relative-pose errors over *all*
image pairs (rotation error and translation-direction error in degrees, :mod:`.metrics`; a pair
with an unregistered image is a failure, error ``inf``), their AUC@5/10/20 of the larger of the two
errors (the LoFTR pose protocol applied to every pair of the sequence), median errors, mean
reprojection error, 3D points and wall time. A relative pose does not depend on the reconstruction's
gauge (its scale, rotation and origin) except through the translation's direction, which is scale
free, so no alignment is needed.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import time
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from ..errors import UserError
from .metrics import error_auc, relative_pose_error

SFM_SEED = 150_004
SFM_FAMILIES = ("room", "clutter", "street", "plaza")
SFM_FRAMES = 40
SFM_SIZE = (640, 480)
SFM_METHODS = ("affineformer", "affineformer-refined", "affineformer-unrefined", "colmap-sift")
#: ``reconstruct`` options of each affineformer method (beyond the pairs and the camera mode): its
#: defaults, and with the track refinement on and off whatever the default is.
AFFINEFORMER_OPTIONS = {
    "affineformer": [],
    "affineformer-refined": ["--refine-tracks", "1"],
    "affineformer-unrefined": ["--refine-tracks", "0"],
}
#: COLMAP threads of every stage of every method (SIFT extraction and matching, geometric verification,
#: mapping): one. Two multithreaded runs of an 8-frame sequence differed by up to 50 AUC@5 points, one
#: mapping thread alone still left 0.13 between two runs; every COLMAP stage on one thread repeats
#: exactly (docs/design.md "SfM benchmark"). The network's matching keeps torch's threads.
COLMAP_THREADS = 1
AUC_THRESHOLDS = (5.0, 10.0, 20.0)
#: Statistics of a method that returned no model.
NO_MODEL = {"points": 0, "reprojection_error": float("nan"), "track_length": float("nan"),
            "focal": float("nan")}
#: Redraws of a sequence's camera path (each with a smaller sweep) before the sweep is accepted as is.
PATH_TRIES = 12


@dataclass(frozen=True)
class Sequence:
    """A rendered sequence: ``frames`` folder of ``names``, shared ``K`` ``(3, 3)`` and per-frame
    world-to-camera ``T_cw`` ``(N, 4, 4)`` (docs/conventions.md pixels)."""

    name: str
    folder: Path
    names: tuple[str, ...]
    K: np.ndarray
    T_cw: np.ndarray

    @property
    def frames(self) -> Path:
        return self.folder / "frames"

    def poses(self) -> dict[str, np.ndarray]:
        return dict(zip(self.names, self.T_cw, strict=True))


def _renderer_hash() -> str:
    from ..data import scene_families, synthetic, textures

    src = "".join(inspect.getsource(m) for m in (synthetic, scene_families, textures))
    return hashlib.sha1(src.encode("utf-8")).hexdigest()[:10]


def sequence_scene(rng: np.random.Generator, family: str, n_keys: int):
    """Scene (one lighting) and used texture keys of ``family``."""
    from ..data.scene_families import family as family_preset
    from ..data.scene_families import sample_family_scene
    from ..data.synthetic import sample_scene

    fam = family_preset(family)
    if fam.layout == "room":
        return sample_scene(rng, list(range(n_keys)))
    scene, used, _ = sample_family_scene(rng, fam, n_keys)
    return scene, used


def sequence_cameras(
    rng: np.random.Generator, scene, layout: str, n_frames: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """``K`` and ``(n_frames, 4, 4)`` world-to-camera poses: camera 0 and a target it sees as for a
    pair (:func:`affineformer.data.scene_families.sample_family_cameras`), then an orbit about the
    target by a total sweep of 40-80 degrees (random sign) with a rise of up to 10 degrees (indoors
    also down by up to 5), a distance change of up to 20 % and a slowly drifting aim. A path on which
    some camera would stand inside an object, below the ground or not see the target is redrawn with
    a 15 % smaller sweep, rise and distance change, and after :data:`PATH_TRIES` such redraws from a
    new camera 0 and target."""
    from ..data.scene_families import _camera_ok, _first_camera, _sees, fam_outdoor
    from ..data.synthetic import intrinsics, look_at

    fov = math.radians(rng.uniform(55.0, 70.0))
    K = intrinsics(width / (2 * math.tan(fov / 2)), width, height)
    s = np.linspace(0.0, 1.0, n_frames)
    centres: list[np.ndarray] = []
    for _ in range(6):
        c0, target = _first_camera(rng, scene, layout)
        sweep = math.radians(rng.uniform(40.0, 80.0)) * rng.choice([-1.0, 1.0])
        rise = math.radians(rng.uniform(0.0, 10.0) if fam_outdoor(layout) else rng.uniform(-5.0, 10.0))
        log_dist = rng.uniform(-0.2, 0.2)
        drift = rng.normal(0.0, 0.05, 3) * np.linalg.norm(target - c0)
        for _ in range(PATH_TRIES):
            v = c0 - target
            centres = []
            for u in s:
                cy, sy = math.cos(sweep * u), math.sin(sweep * u)
                w = np.array([cy * v[0] + sy * v[2], v[1], -sy * v[0] + cy * v[2]])
                horiz = max(math.hypot(w[0], w[2]), 1e-6)
                ang = math.atan2(-w[1], horiz) + rise * u
                r = np.linalg.norm(w) * math.exp(log_dist * u)
                ca = math.cos(ang)
                centres.append(target + r * np.array([w[0] / horiz * ca, -math.sin(ang), w[2] / horiz * ca]))
            if all(_camera_ok(scene, c, layout) and _sees(scene, c, target) for c in centres[1:]):
                T = np.stack([look_at(c, target + drift * u) for c, u in zip(centres, s, strict=True)])
                return K, T
            sweep, rise, log_dist = 0.85 * sweep, 0.85 * rise, 0.85 * log_dist
    raise UserError("could not place a camera path in this scene; try another seed")


def sequence_setup(family: str, seed: int, n_frames: int, size: tuple[int, int]):
    """Scene, texture atlas, ``K`` and ``(n_frames, 4, 4)`` world-to-camera poses of the sequence of
    ``family`` in stream ``seed`` (held-out textures); what :func:`render_sequence` renders."""
    from ..data.scene_families import family as family_preset
    from ..data.synthetic import TextureAtlas
    from ..data.textures import TextureSource

    rng = np.random.default_rng([seed, SFM_FAMILIES.index(family) if family in SFM_FAMILIES else 99])
    textures = TextureSource(split="val")
    keys = textures.draw_keys(rng, 12)
    scene, used = sequence_scene(rng, family, len(keys))
    K, T = sequence_cameras(rng, scene, family_preset(family).layout, n_frames, int(size[0]), int(size[1]))
    atlas = TextureAtlas.build([textures.get(keys[k]) for k in used])
    return scene, atlas, K, T


def render_sequence(
    family: str, cache: str | Path, seed: int = SFM_SEED, n_frames: int = SFM_FRAMES,
    size: tuple[int, int] = SFM_SIZE, supersample: int = 2,
) -> Sequence:
    """Render (or reuse from ``cache``) the sequence of ``family``; see the module docstring."""
    import cv2

    from ..data.scene_families import family as family_preset
    from ..data.synthetic import render_view
    from ..io import atomic_output

    try:
        family_preset(family)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if n_frames < 2:
        raise UserError(f"a sequence needs at least 2 frames, got {n_frames}")
    w, h = int(size[0]), int(size[1])
    key = f"{family}_s{seed}_{w}x{h}_n{n_frames}_ss{supersample}_{_renderer_hash()}"
    folder = Path(cache).expanduser() / key
    gt_path = folder / "gt.json"
    names = tuple(f"{k:03d}.png" for k in range(n_frames))
    if not gt_path.is_file():
        scene, atlas, K, T = sequence_setup(family, seed, n_frames, (w, h))
        (folder / "frames").mkdir(parents=True, exist_ok=True)
        for name, T_k in zip(names, T, strict=True):
            img = render_view(scene, atlas, K, T_k, w, h, supersample)["image"]
            ok, png = cv2.imencode(".png", np.rint(img * 255).astype(np.uint8))
            if not ok:
                raise UserError(f"could not encode {folder / 'frames' / name}")
            with atomic_output(folder / "frames" / name) as tmp:
                Path(tmp).write_bytes(png.tobytes())
        with atomic_output(gt_path) as tmp:
            Path(tmp).write_text(json.dumps({"K": K.tolist(), "T_cw": T.tolist(), "names": names}))
    doc = json.loads(gt_path.read_text())
    return Sequence(f"{family}", folder, tuple(doc["names"]), np.array(doc["K"]), np.array(doc["T_cw"]))


def pairwise_errors(gt: dict[str, np.ndarray], est: dict[str, np.ndarray]) -> list[dict]:
    """Relative-pose errors over all pairs of ``gt``'s images (sorted names): ``{"pair", "rot",
    "trans", "error"}`` in degrees, ``inf`` where an image of the pair is not in ``est``. Poses are
    world-to-camera ``(4, 4)``; the relative pose of ``(a, b)`` is ``T_b T_a^-1``."""
    rows = []
    for a, b in combinations(sorted(gt), 2):
        T_gt = gt[b] @ np.linalg.inv(gt[a])
        if a in est and b in est:
            T = est[b] @ np.linalg.inv(est[a])
            rot, trans = relative_pose_error(T_gt, T[:3, :3], T[:3, 3])
        else:
            rot, trans = relative_pose_error(T_gt, None, None)
        rows.append({"pair": (a, b), **pair_error(rot, trans)})
    return rows


def pair_error(rot: float, trans: float) -> dict:
    """A pair's row of errors (degrees): rotation, translation direction, and the ``error`` the AUC
    reads, the larger of the two."""
    return {"rot": rot, "trans": trans, "error": max(rot, trans)}


def summarize(rows: list[dict], registered: int, n_images: int) -> dict:
    """AUC@5/10/20 of the pairwise errors, median rotation and translation errors (over all pairs,
    failures included as ``inf``), registered images."""
    err = np.array([r["error"] for r in rows], dtype=np.float64)
    auc = error_auc(err, AUC_THRESHOLDS)
    return {
        **{f"auc@{t:g}": 100.0 * auc[t] for t in AUC_THRESHOLDS},
        "median_rot": float(np.median([r["rot"] for r in rows])),
        "median_trans": float(np.median([r["trans"] for r in rows])),
        "registered": int(registered),
        "images": int(n_images),
        "failed_pairs": int(np.sum(~np.isfinite(err))),
    }


def reconstruction_poses(model) -> tuple[dict[str, np.ndarray], dict]:
    """World-to-camera poses by image name of ``model`` (a COLMAP model folder, or a
    ``pycolmap.Reconstruction`` already in memory), and its statistics (``points``,
    ``reprojection_error``, mean ``track_length``, the first camera's ``focal`` length in pixels)."""
    from ..sfm.database import import_pycolmap

    pycolmap = import_pycolmap()
    rec = model if isinstance(model, pycolmap.Reconstruction) else pycolmap.Reconstruction(str(model))
    poses = {
        im.name: np.vstack([im.cam_from_world().matrix(), [0.0, 0.0, 0.0, 1.0]])
        for im in rec.images.values() if im.has_pose
    }
    cameras = list(rec.cameras.values())
    stats = {"points": int(rec.num_points3D()),
             "reprojection_error": float(rec.compute_mean_reprojection_error()),
             "track_length": float(rec.compute_mean_track_length()),
             "focal": float(cameras[0].focal_length) if cameras else float("nan")}
    return poses, stats


def reconstruct_argv(seq: Sequence, work: Path, pairs: str) -> list[str]:
    """The benchmark's ``affineformer reconstruct`` command line on ``seq`` into ``work`` (single
    camera, ``pairs``, quiet, COLMAP on :data:`COLMAP_THREADS`), before any extra options."""
    return ["reconstruct", str(seq.frames), str(work), "--pairs", pairs, "--camera-mode", "single", "--quiet",
            "--colmap-threads", str(COLMAP_THREADS)]


def run_affineformer(seq: Sequence, work: Path, pairs: str, extra: list[str] | None = None):
    """``affineformer reconstruct`` on ``seq`` (single camera, ``pairs``, COLMAP on
    :data:`COLMAP_THREADS`) -> poses, stats (with the seconds of its stages, ``seconds_<stage>``)."""
    from ..cli import main as cli_main

    out = work
    args = reconstruct_argv(seq, out, pairs)
    model = out / "sparse" / "0"
    ok = cli_main(args + list(extra or [])) == 0 and model.is_dir()
    timing_file = out / "timings.json"
    stages = json.loads(timing_file.read_text()) if timing_file.is_file() else {}
    poses, stats = reconstruction_poses(model) if ok else ({}, dict(NO_MODEL))
    stats.update({f"seconds_{k}": float(v) for k, v in stages.items()})
    return poses, stats


def run_colmap_sift(seq: Sequence, work: Path, pairs: str, threads: int = COLMAP_THREADS):
    """pycolmap's SIFT pipeline (:func:`affineformer.data.real.pseudo_gt.sift_reconstruction`:
    extraction, matching of the same pairs, incremental mapping, all on ``threads``) on ``seq`` with
    one shared camera of the model ``affineformer reconstruct`` uses (SIMPLE_RADIAL) -> poses, stats
    (with ``seconds_<stage>``)."""
    from ..data.real.pseudo_gt import sift_reconstruction

    overlap = sequential_overlap(pairs)
    stages: dict = {}
    try:
        model = sift_reconstruction(
            seq.frames, work / "colmap-sift", list(seq.names), single_camera=True,
            matching="exhaustive" if overlap is None else "sequential", overlap=overlap or 1,
            quadratic_overlap=False, num_threads=threads, timings=stages,
        )
        poses, stats = reconstruction_poses(model)
    except UserError:
        poses, stats = {}, dict(NO_MODEL)
    stats.update({f"seconds_{k}": float(v) for k, v in stages.items()})
    return poses, stats


def sequential_overlap(pairs: str) -> int | None:
    """N of "sequential:N" ("sequential" = the reconstruct command's default), None for "exhaustive"."""
    from ..sfm import pairs as pair_specs

    if pairs == "exhaustive":
        return None
    n = pair_specs.sequential_overlap(pairs)
    if n is not None:
        return n
    raise UserError(f"the sfm benchmark takes --pairs exhaustive, sequential or sequential:N, got {pairs!r}")


def evaluate_sfm(
    sequences: list[Sequence], methods: tuple[str, ...], work_dir: str | Path, pairs: str = "sequential:5",
    extra_args: list[str] | None = None,
) -> dict:
    """Run every method on every sequence (in turn, same pairs scheme); per sequence and overall
    metrics (overall: the pairs of all sequences pooled). ``extra_args``: more ``reconstruct``
    options for the affineformer methods. Each sequence's entry keeps its pairs' errors
    (``pair_errors``: ``[rot, trans]`` in degrees per pair, sorted pair order), so that runs on
    disjoint sequences pool exactly (:func:`pool_results`)."""
    work_dir = Path(work_dir)
    sequential_overlap(pairs)  # a bad scheme fails before any reconstruction
    out: dict = {"pairs": pairs, "methods": {}}
    for m in methods:
        if m not in SFM_METHODS:
            raise UserError(f"unknown sfm method {m!r}; choose from {', '.join(SFM_METHODS)}")
    for m in methods:
        per_seq = {}
        for seq in sequences:
            work = work_dir / seq.folder.name
            work.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            if m in AFFINEFORMER_OPTIONS:
                options = AFFINEFORMER_OPTIONS[m] + list(extra_args or [])
                poses, stats = run_affineformer(seq, work / m, pairs, options)
            else:
                poses, stats = run_colmap_sift(seq, work, pairs)
            dt = time.perf_counter() - t0
            rows = pairwise_errors(seq.poses(), poses)
            row = summarize(rows, len(set(poses) & set(seq.names)), len(seq.names))
            row.update(stats, seconds=dt, pair_errors=[[r["rot"], r["trans"]] for r in rows])
            per_seq[seq.name] = row
        out["methods"][m] = {"overall": overall_row(per_seq), "sequences": per_seq}
    return out


def overall_row(per_seq: dict[str, dict]) -> dict:
    """The ``overall`` entry of a method from its sequences' entries (each with ``pair_errors``): the
    metrics of :func:`summarize` over all their pairs pooled, the registered images, points and
    seconds (each stage's too) summed, the mean of the finite reprojection errors."""
    pooled = [pair_error(float(r), float(t)) for row in per_seq.values() for r, t in row["pair_errors"]]
    reg = sum(int(r["registered"]) for r in per_seq.values())
    n_img = sum(int(r["images"]) for r in per_seq.values())
    errs = [r["reprojection_error"] for r in per_seq.values() if np.isfinite(r["reprojection_error"])]
    overall = {**summarize(pooled, reg, n_img),
               "seconds": float(sum(r["seconds"] for r in per_seq.values())),
               "points": int(sum(r["points"] for r in per_seq.values())),
               "reprojection_error": float(np.mean(errs)) if errs else float("nan")}
    for key in sorted({k for r in per_seq.values() for k in r if k.startswith("seconds_")}):
        overall[key] = float(sum(r.get(key, 0.0) for r in per_seq.values()))
    return overall


def pool_results(runs: list[dict], names: list[str] | None = None) -> dict:
    """One result of the benchmark from runs on disjoint sequences (the dicts :func:`evaluate_sfm`
    returns, as read back from their results.json): every method's sequences gathered and its
    ``overall`` recomputed from all their pairs (:func:`overall_row`), as if one run had done them
    all. The runs must share the pairs scheme and the stream (``seed``), and every method must end
    up with the same sequences. ``names``: labels of the runs in error messages."""
    if not runs:
        raise UserError("nothing to pool")
    names = list(names) if names else [f"run {i + 1}" for i in range(len(runs))]
    for key in ("pairs", "seed"):
        values = sorted({json.dumps(r.get(key)) for r in runs})
        if len(values) > 1:
            raise UserError(f"the runs differ in {key} ({', '.join(values)}); pool runs of one benchmark")
    gathered: dict[str, dict[str, dict]] = {}
    for run, name in zip(runs, names, strict=True):
        for m, entry in run.get("methods", {}).items():
            into = gathered.setdefault(m, {})
            for seq, row in entry.get("sequences", {}).items():
                if seq in into:
                    raise UserError(f"{name}: sequence {seq!r} of {m} is in another pooled run too")
                if "pair_errors" not in row:
                    raise UserError(f"{name}: sequence {seq!r} of {m} has no pair errors (a results.json "
                                    "written before they were kept); run it again")
                into[seq] = row
    covered = {m: sorted(seqs) for m, seqs in gathered.items()}
    if len({tuple(v) for v in covered.values()}) > 1:
        listed = "; ".join(f"{m}: {', '.join(v)}" for m, v in covered.items())
        raise UserError(f"the pooled runs do not give every method the same sequences ({listed})")
    out: dict = {"pairs": runs[0].get("pairs"), "seed": runs[0].get("seed"), "pooled": names, "methods": {}}
    for m, per_seq in gathered.items():
        out["methods"][m] = {"overall": overall_row(per_seq), "sequences": per_seq}
    return out
