"""Pseudo ground truth of a real image set: a full COLMAP reconstruction with bundle adjustment.

This is how MegaDepth-style ground truth is made. pycolmap runs SIFT extraction, matching
(exhaustive, or sequential for long videos), incremental mapping with bundle adjustment, and
undistortion to pinhole cameras. The poses of all registered images are then adjusted jointly, which
makes them far more accurate than any two-view estimate. The undistorted images are what the
benchmark shows the matchers, so the evaluation's pinhole model holds exactly.

A :class:`SceneModel` keeps, per registered image, ``K``, the world-to-camera pose and the sparse
observations ``(image, point3D, x, y)``. The pairs and the training correspondences come from these.
Quality figures (registered/total images, mean reprojection error, points) travel with the model, so
the reconstruction can be checked before it is trusted.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import UserError

#: COLMAP camera model of the reconstruction, before undistortion.
CAMERA_MODEL = "SIMPLE_RADIAL"

#: Seeds of the repeated reconstructions of an evaluation scene: the first gives the ground truth, the
#: others measure how far its relative poses move with COLMAP's random choices (initial pair, RANSAC
#: samples), see :func:`pose_spread`.
GT_SEEDS = (0, 1, 2)


@dataclass
class SceneModel:
    """A reconstruction in arrays (undistorted, pinhole).

    ``names`` ``N`` image file names (in ``image_dir``), ``K`` ``(N, 3, 3)``, ``T_cw`` ``(N, 4, 4)``
    world-to-camera, ``sizes`` ``(N, 2)`` as ``(width, height)``, ``points`` ``(P, 3)`` world points,
    ``obs_image`` / ``obs_point`` ``(M,)`` and ``obs_xy`` ``(M, 2)``: image index, point index and pixel
    of every observation (docs/conventions.md pixel centres). ``stats``: ``registered``,
    ``input_images``, ``points``, ``mean_reprojection_error_px``, ``mean_track_length``.
    """

    names: list[str]
    K: np.ndarray
    T_cw: np.ndarray
    sizes: np.ndarray
    points: np.ndarray
    obs_image: np.ndarray
    obs_point: np.ndarray
    obs_xy: np.ndarray
    stats: dict

    def save(self, path: str | Path) -> None:
        """Write the model as one ``.npz`` (the stats as JSON inside)."""
        np.savez_compressed(
            path,
            names=np.array(self.names),
            K=self.K,
            T_cw=self.T_cw,
            sizes=self.sizes,
            points=self.points.astype(np.float32),
            obs_image=self.obs_image.astype(np.int32),
            obs_point=self.obs_point.astype(np.int32),
            obs_xy=self.obs_xy.astype(np.float32),
            stats=np.array(json.dumps(self.stats)),
        )

    @classmethod
    def load(cls, path: str | Path) -> SceneModel:
        with np.load(path) as z:
            return cls(
                names=[str(n) for n in z["names"]],
                K=z["K"].astype(np.float64),
                T_cw=z["T_cw"].astype(np.float64),
                sizes=z["sizes"].astype(np.int64),
                points=z["points"].astype(np.float64),
                obs_image=z["obs_image"].astype(np.int64),
                obs_point=z["obs_point"].astype(np.int64),
                obs_xy=z["obs_xy"].astype(np.float64),
                stats=json.loads(str(z["stats"])),
            )

    def relative_pose(self, i: int, j: int) -> np.ndarray:
        """``(4, 4)`` pose of camera ``j`` relative to camera ``i`` (``T_j T_i^-1``, camera i -> camera j)."""
        return self.T_cw[j] @ np.linalg.inv(self.T_cw[i])

    def centre(self, i: int) -> np.ndarray:
        """``(3,)`` camera centre of image ``i`` in world coordinates."""
        R, t = self.T_cw[i, :3, :3], self.T_cw[i, :3, 3]
        return -R.T @ t

    def points_of(self, i: int) -> np.ndarray:
        """Sorted unique point indices observed by image ``i``."""
        return np.unique(self.obs_point[self.obs_image == i])


def _image_names(image_dir: Path, image_names: Sequence[str] | None) -> list[str]:
    """``image_names`` sorted, or every file of ``image_dir`` when None or empty."""
    if image_names:
        return sorted(image_names)
    return sorted(p.name for p in Path(image_dir).iterdir() if p.is_file())


def sift_reconstruction(
    image_dir: str | Path,
    work_dir: str | Path,
    image_names: Sequence[str] | None = None,
    single_camera: bool = True,
    matching: str = "exhaustive",
    max_features: int = 8192,
    num_threads: int = -1,
    seed: int = 0,
    K: np.ndarray | None = None,
    overlap: int = 12,
    quadratic_overlap: bool = True,
    mapping_threads: int | None = None,
    timings: dict | None = None,
    focal: float | None = None,
) -> Path:
    """COLMAP's own SIFT pipeline on the images of ``image_dir``: extraction, matching, incremental
    mapping with bundle adjustment. Returns the folder of the model with the most registered images
    (``work_dir/sparse/N``); arguments as for :func:`reconstruct`; ``overlap`` is the window of
    sequential matching (each image with the next ``overlap`` images) and ``quadratic_overlap``
    COLMAP's extension of it to the images ``2^k`` further on; ``mapping_threads``: threads of the
    mapping alone (default ``num_threads``); ``timings``: if given, receives the seconds of
    ``extraction``, ``matching`` (with COLMAP's verification) and ``mapping``; ``focal``: hold the
    SIMPLE_RADIAL camera's focal length at this value in pixels (principal point at the image centre,
    radial term estimated), to probe how well the images determine it (ignored when ``K`` is given)."""
    from ...sfm.database import import_pycolmap
    from ...sfm.pipeline import StageClock

    pycolmap = import_pycolmap()
    image_dir, work = Path(image_dir), Path(work_dir)
    if work.exists():
        shutil.rmtree(work)
    (work / "sparse").mkdir(parents=True)
    db = work / "database.db"
    names = _image_names(image_dir, image_names)
    if len(names) < 2:
        raise UserError(f"{image_dir}: need at least two images to reconstruct, found {len(names)}")
    pycolmap.set_random_seed(seed)
    lap = StageClock(timings).lap
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = CAMERA_MODEL
    if focal is not None and K is None:
        import cv2

        h, w = cv2.imread(str(image_dir / names[0]), cv2.IMREAD_GRAYSCALE).shape
        reader.camera_params = f"{float(focal)},{w / 2},{h / 2},0"
    if K is not None:  # COLMAP's pixel origin is the corner of the first pixel: +0.5
        reader.camera_model = "PINHOLE"
        reader.camera_params = ",".join(
            str(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)
        )
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = num_threads
    extraction.sift.max_num_features = max_features
    mode = pycolmap.CameraMode.SINGLE if single_camera or K is not None else pycolmap.CameraMode.PER_IMAGE
    pycolmap.extract_features(
        db,
        image_dir,
        image_names=names,
        camera_mode=mode,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    lap("extraction")
    matching_options = pycolmap.FeatureMatchingOptions()
    matching_options.num_threads = num_threads
    if matching == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=matching_options, device=pycolmap.Device.cpu)
    elif matching == "sequential":
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = int(overlap)
        pairing.quadratic_overlap = bool(quadratic_overlap)
        pycolmap.match_sequential(
            db, matching_options=matching_options, pairing_options=pairing, device=pycolmap.Device.cpu
        )
    else:
        raise ValueError(f"unknown matching {matching!r}")
    lap("matching")
    options = pycolmap.IncrementalPipelineOptions()
    options.num_threads = num_threads if mapping_threads is None else int(mapping_threads)
    options.random_seed = seed
    if K is not None:
        options.ba_refine_focal_length = False
        options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
    elif focal is not None:
        options.ba_refine_focal_length = False
    models = pycolmap.incremental_mapping(db, image_dir, work / "sparse", options)
    lap("mapping")
    if not models:
        raise UserError(f"{image_dir}: COLMAP registered no model")
    best = max(models, key=lambda k: models[k].num_reg_images())
    return work / "sparse" / str(best)


def reconstruct(
    image_dir: str | Path,
    work_dir: str | Path,
    image_names: Sequence[str] | None = None,
    single_camera: bool = True,
    matching: str = "exhaustive",
    max_features: int = 8192,
    num_threads: int = -1,
    seed: int = 0,
    K: np.ndarray | None = None,
) -> tuple[SceneModel, Path]:
    """Reconstruct the images of ``image_dir`` and undistort them.

    Args:
        image_dir: folder of the images. image_names: the subset to use (default: all files).
        work_dir: scratch and output folder (``database.db``, ``sparse/``, ``undistorted/``); it is
            emptied first.
        single_camera: one shared camera (one video, one photo camera) or one per image.
        matching: "exhaustive" or "sequential" (consecutive frames plus loop closure by overlap).
        seed: COLMAP's random seed (the mapping is deterministic for a seed on one thread count).
        K: ``(3, 3)`` known pinhole intrinsics shared by all images (docs/conventions.md pixels): kept
            fixed instead of estimated (a calibrated camera); None estimates a SIMPLE_RADIAL camera.
    Returns:
        The largest model as a :class:`SceneModel` of the undistorted images, and the folder of those
        images (``work_dir/undistorted/images``).
    """
    from ...sfm.database import import_pycolmap

    pycolmap = import_pycolmap()
    names = _image_names(Path(image_dir), image_names)
    sparse = sift_reconstruction(
        image_dir, work_dir, names, single_camera, matching, max_features, num_threads, seed, K
    )
    out = Path(work_dir) / "undistorted"
    pycolmap.undistort_images(out, sparse, Path(image_dir))
    rec = pycolmap.Reconstruction(str(out / "sparse"))
    model = scene_model(rec, num_input_images=len(names))
    return model, out / "images"


def sparse_poses(sparse: str | Path) -> dict[str, np.ndarray]:
    """World-to-camera ``(4, 4)`` pose of every registered image of a COLMAP model folder, by name
    (undistortion keeps the poses, so a distorted model's poses are its undistorted model's)."""
    from ...sfm.database import import_pycolmap

    rec = import_pycolmap().Reconstruction(str(sparse))
    return {
        im.name: np.vstack([im.cam_from_world().matrix(), [0.0, 0.0, 0.0, 1.0]])
        for im in rec.images.values()
        if im.has_pose
    }


def repeat_poses(
    image_dir: str | Path, work_dir: str | Path, image_names: Sequence[str], seeds: Sequence[int], **kwargs
) -> list[dict[str, np.ndarray]]:
    """:func:`sparse_poses` of :func:`sift_reconstruction` of the same images once per seed (in
    ``work_dir/seed<k>``, removed after); ``kwargs`` as for :func:`sift_reconstruction` (the same
    options as the ground truth's, so that only the seed differs). A seed whose run registers nothing
    gives an empty dict."""
    out = []
    for seed in seeds:
        work = Path(work_dir) / f"seed{seed}"
        try:
            out.append(sparse_poses(sift_reconstruction(image_dir, work, image_names, seed=seed, **kwargs)))
        except UserError:
            out.append({})
        shutil.rmtree(work, ignore_errors=True)
    return out


def pose_spread(model: SceneModel, repeats: Sequence[dict[str, np.ndarray]]) -> dict[tuple[int, int], float]:
    """How far the ground truth of each pair moves between reconstructions.

    For every image pair ``(i, j)``, ``i < j``, of ``model``: the largest pose error (the benchmark's
    ``max(rotation error, translation-direction error)``, degrees) of a repeat's relative pose
    ``T_j T_i^-1`` against the model's; ``inf`` where a repeat did not register both images. Poses
    are compared relative to each other, so each repeat's own gauge (origin, rotation, scale) cancels.
    """
    from ...evaluation.metrics import pose_error

    spread = {}
    for i in range(len(model.names)):
        for j in range(i + 1, len(model.names)):
            worst, truth = 0.0, model.relative_pose(i, j)
            for poses in repeats:
                a, b = poses.get(model.names[i]), poses.get(model.names[j])
                if a is None or b is None:
                    worst = float("inf")
                    break
                rel = b @ np.linalg.inv(a)
                worst = max(worst, pose_error(truth, rel[:3, :3], rel[:3, 3]))
            spread[(i, j)] = worst
    return spread


def scene_model(rec, num_input_images: int) -> SceneModel:
    """:class:`SceneModel` of a pinhole ``pycolmap.Reconstruction`` (registered images by name)."""
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    pid_index = {pid: k for k, pid in enumerate(sorted(rec.points3D))}
    names, Ks, Ts, sizes = [], [], [], []
    oi, op, oxy = [], [], []
    for n, im in enumerate(images):
        cam = rec.cameras[im.camera_id]
        if cam.model.name not in ("PINHOLE", "SIMPLE_PINHOLE"):
            raise ValueError(f"camera of {im.name} is {cam.model.name}, expected an undistorted pinhole")
        names.append(im.name)
        K = np.array(cam.calibration_matrix(), dtype=np.float64)
        K[:2, 2] -= 0.5  # COLMAP's pixel origin is the corner of the first pixel; ours is its centre
        Ks.append(K)
        Ts.append(np.vstack([im.cam_from_world().matrix(), [0.0, 0.0, 0.0, 1.0]]))
        sizes.append((cam.width, cam.height))
        for p2 in im.points2D:
            if p2.has_point3D():
                oi.append(n)
                op.append(pid_index[p2.point3D_id])
                oxy.append(np.asarray(p2.xy, dtype=np.float64) - 0.5)
    points = np.array([rec.points3D[pid].xyz for pid in sorted(rec.points3D)], dtype=np.float64).reshape(
        -1, 3
    )
    stats = {
        "registered": len(images),
        "input_images": int(num_input_images),
        "points": int(rec.num_points3D()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0,
    }
    return SceneModel(
        names=names,
        K=np.array(Ks, dtype=np.float64).reshape(-1, 3, 3),
        T_cw=np.array(Ts, dtype=np.float64).reshape(-1, 4, 4),
        sizes=np.array(sizes, dtype=np.int64).reshape(-1, 2),
        points=points,
        obs_image=np.array(oi, dtype=np.int64),
        obs_point=np.array(op, dtype=np.int64),
        obs_xy=np.array(oxy, dtype=np.float64).reshape(-1, 2),
        stats=stats,
    )


@dataclass(frozen=True)
class PairRule:
    """Which image pairs of a model make pose pairs (fixed before any matcher ran on them).

    ``min_shared``: fewest 3D points seen by both; ``overlap``: range of ``shared / min(points of
    either)``; ``min_angle_deg``: median triangulation angle of the shared points (below it the
    translation direction is ill-posed for any two-view method); ``max_pairs``: at most this many
    per scene, evenly spread over the overlap range (hardest to easiest).
    """

    min_shared: int = 50
    overlap: tuple[float, float] = (0.1, 1.0)
    min_angle_deg: float = 2.0
    max_pairs: int = 60
    # Largest pose spread (:func:`pose_spread`, degrees) of a pair's ground truth over the repeated
    # reconstructions. 1 deg is a fifth of the smallest AUC threshold (5 deg): a pair whose ground truth
    # moves more than that between equally valid reconstructions cannot rank methods at AUC@5. Decided
    # on 2026-12-24 before any method ran on the rebuilt pairs (the hallway's focal length moved
    # 1742-1820 px between runs, seeds 0-2 on one and two threads, and its relative poses up to 3.4 deg).
    max_spread_deg: float = 1.0


def pair_statistics(model: SceneModel, i: int, j: int) -> dict:
    """``shared`` points, ``overlap`` score and ``angle_deg`` (median triangulation angle) of ``(i, j)``."""
    pi, pj = model.points_of(i), model.points_of(j)
    shared = np.intersect1d(pi, pj, assume_unique=True)
    overlap = len(shared) / max(1, min(len(pi), len(pj)))
    if len(shared) == 0:
        return {"shared": 0, "overlap": 0.0, "angle_deg": 0.0}
    X = model.points[shared]
    a, b = X - model.centre(i), X - model.centre(j)
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
    angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))
    return {"shared": int(len(shared)), "overlap": float(overlap), "angle_deg": angle}


def pair_passes(stats: dict, rule: PairRule) -> bool:
    """Whether a pair's :func:`pair_statistics` pass ``rule`` (the spread aside)."""
    lo, hi = rule.overlap
    return (
        stats["shared"] >= rule.min_shared
        and lo <= stats["overlap"] <= hi
        and stats["angle_deg"] >= rule.min_angle_deg
    )


def select_pairs(
    model: SceneModel, rule: PairRule = PairRule(), spread: dict[tuple[int, int], float] | None = None
) -> list[dict]:
    """Pairs ``{"i", "j", "shared", "overlap", "angle_deg"}`` of ``model`` that pass ``rule``, sorted
    by overlap and thinned evenly to ``rule.max_pairs``. ``spread``: per pair ``(i, j)``, ``i < j``, the
    ground truth's :func:`pose_spread`; given, pairs above ``rule.max_spread_deg`` are refused and the
    others carry ``spread_deg``."""
    from ...evaluation.benchmarks import subsample

    keep = []
    for i in range(len(model.names)):
        for j in range(i + 1, len(model.names)):
            s = pair_statistics(model, i, j)
            if spread is not None:
                s["spread_deg"] = float(spread.get((i, j), float("inf")))
                if not s["spread_deg"] <= rule.max_spread_deg:
                    continue
            if pair_passes(s, rule):
                keep.append({"i": i, "j": j, **s})
    keep.sort(key=lambda p: (p["overlap"], p["i"], p["j"]))
    return subsample(keep, rule.max_pairs)
