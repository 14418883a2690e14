"""Write merged matches to a COLMAP database, verify them and map them (pycolmap's incremental or
global mapper).

Coordinates: affineformer keypoints put the centre of the top-left pixel at ``(0, 0)``; COLMAP puts
the image corner there (pixel centre at ``(0.5, 0.5)``), so ``+0.5`` is added when writing.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..io import unique_temp_path
from .merge import MergedMatches

#: Offset from affineformer's pixel convention to COLMAP's.
COLMAP_OFFSET = 0.5

CAMERA_MODES = ("auto", "single", "per_image", "per_folder")
#: COLMAP's growth factor between two global bundle adjustments of the incremental mapper (frames and
#: points): :func:`mapping_options` keeps COLMAP's own unless told otherwise.
COLMAP_GLOBAL_BA_GROWTH = 1.1
#: COLMAP's bound on the median triangulation angle of the initial image pair, in degrees (relaxed by
#: the mapper itself to 8 and 4 when no pair meets it).
COLMAP_INIT_MIN_TRI_ANGLE = 16.0
#: COLMAP's most rounds of each global bundle adjustment of the mapper (``ba_global_max_refinements``:
#: adjust, re-triangulate, filter, again while the model still changes).
COLMAP_GLOBAL_BA_REFINEMENTS = 5
#: COLMAP's most rounds of each local bundle adjustment of the mapper (``ba_local_max_refinements``:
#: adjust the newest image's neighbourhood, merge and complete its tracks, filter, again while many
#: observations changed).
COLMAP_LOCAL_BA_REFINEMENTS = 2
#: the mappers :func:`run_mapping` runs: COLMAP's incremental one, and its global one (GLOMAP, Pan et
#: al. ECCV 2024, part of COLMAP since 3.12): rotation averaging, global positioning of cameras and
#: points, then bundle adjustment and re-triangulation.
MAPPERS = ("incremental", "global")


def import_pycolmap() -> Any:
    """Import pycolmap safely.

    pycolmap's extension module exports its own zlib symbols; when it is loaded before the system
    zlib, later PNG writes by OpenCV or matplotlib crash the process. Loading zlib and OpenCV first
    avoids that.
    """
    import zlib  # noqa: F401

    import cv2  # noqa: F401

    try:
        import pycolmap
    except ImportError:
        raise UserError("reconstruction needs pycolmap: pip install 'affineformer[sfm]'") from None
    return pycolmap


@dataclass(frozen=True)
class ReconstructionSummary:
    """What the mapper produced (the largest model)."""

    num_images: int
    num_registered: int
    num_points3D: int
    mean_reprojection_error: float
    num_models: int
    path: Path | None
    #: the initial pair's triangulation-angle bound (degrees) of the mapping that gave this model
    init_min_tri_angle: float = COLMAP_INIT_MIN_TRI_ANGLE
    #: whether the mapping kept the cameras' prior intrinsics fixed and freed them afterwards
    prior_intrinsics: bool = False
    #: 3D points of the free mapping when the collapse retry mapped again (None: no retry ran)
    collapsed_points3D: int | None = None
    #: which mapper made this model (:data:`MAPPERS`)
    mapper: str = "incremental"
    #: images the incremental mapping registered when the global retry mapped again (None: no retry ran)
    partial_registered: int | None = None

    def __str__(self) -> str:
        return (
            f"registered {self.num_registered}/{self.num_images} images, {self.num_points3D} 3D points, "
            f"mean reprojection error {self.mean_reprojection_error:.3f} px"
            + (f", {self.num_models} models" if self.num_models > 1 else "")
        )


def write_database(
    database_path: str | Path,
    image_dir: str | Path,
    merged: MergedMatches,
    camera_mode: str = "auto",
    camera_params: tuple[float, ...] | None = None,
) -> dict[str, int]:
    """Create a fresh COLMAP database with cameras, images, keypoints and raw matches.

    Cameras come from ``pycolmap.import_images`` (EXIF focal length when present, else COLMAP's
    prior), SIMPLE_RADIAL; ``camera_params``: known ``(f, cx, cy, k)`` for every camera instead (COLMAP's
    pixel convention: the image corner at 0, so a centred principal point is ``(W / 2, H / 2)``).
    Only images that have keypoints are imported. The file appears atomically.

    Returns:
        image name -> COLMAP image id.
    """
    pycolmap = import_pycolmap()
    if camera_mode not in CAMERA_MODES:
        raise UserError(f"unknown camera mode {camera_mode!r}; choose one of {', '.join(CAMERA_MODES)}")
    database_path = Path(database_path)
    names = sorted(merged.keypoints)
    tmp = str(unique_temp_path(database_path))  # COLMAP creates the file itself
    try:
        pycolmap.Database.open(tmp).close()
        mode = getattr(pycolmap.CameraMode, camera_mode.upper())
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        if camera_params is not None:
            reader.camera_params = ",".join(f"{float(v):.17g}" for v in camera_params)
        pycolmap.import_images(tmp, str(image_dir), mode, names, reader)
        db = pycolmap.Database.open(tmp)
        try:
            ids = {image.name: image.image_id for image in db.read_all_images()}
            missing = sorted(set(names) - set(ids))
            if missing:
                raise UserError(f"COLMAP could not import {len(missing)} image(s), e.g. {missing[0]}")
            for name in names:
                kp = merged.keypoints[name].astype(np.float32) + COLMAP_OFFSET
                db.write_keypoints(ids[name], np.ascontiguousarray(kp, dtype=np.float32))
            for (name0, name1), m in merged.matches.items():
                db.write_matches(ids[name0], ids[name1], np.ascontiguousarray(m, dtype=np.uint32))
        finally:
            db.close()
        os.replace(tmp, database_path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return ids


def verify_matches(
    database_path: str | Path, max_error: float = 4.0, min_inliers: int = 15, num_threads: int = -1
) -> int:
    """Run pycolmap's geometric verification on all matched pairs (``num_threads`` threads, -1: all);
    returns the verified pair count."""
    pycolmap = import_pycolmap()
    options = pycolmap.TwoViewGeometryOptions()
    options.ransac.max_error = float(max_error)
    options.min_num_inliers = int(min_inliers)
    options.ransac.random_seed = 0
    verifier = pycolmap.GeometricVerifierOptions()
    verifier.num_threads = int(num_threads)
    pycolmap.geometric_verification(
        str(database_path), verifier_options=verifier, two_view_geometry_options=options
    )
    db = pycolmap.Database.open(str(database_path))
    try:
        return int(db.num_verified_image_pairs())
    finally:
        db.close()


def mapping_options(
    max_error: float = 4.0,
    global_ba_growth: float = COLMAP_GLOBAL_BA_GROWTH,
    init_min_tri_angle: float = COLMAP_INIT_MIN_TRI_ANGLE,
    fixed_intrinsics: bool = False,
    global_ba_refinements: int = COLMAP_GLOBAL_BA_REFINEMENTS,
    ba_tolerance: float = 0.0,
    local_ba_refinements: int = COLMAP_LOCAL_BA_REFINEMENTS,
):
    """pycolmap's incremental-pipeline options, seeded, with one pixel error bound ``max_error`` for
    what COLMAP gives 4 px by default (its SIFT-tuned value): the two-view initialisation, the
    triangulation's merging and completion of tracks and the mapper's outlier filter; absolute pose
    registration gets 3x, as COLMAP's defaults have it (12 px against 4). ``global_ba_growth``: the
    mapper runs a global bundle adjustment whenever the model has grown by this factor in registered
    frames or in 3D points since the last one (COLMAP's ``ba_global_frames_ratio`` and
    ``ba_global_points_ratio``, both 1.1 by default); a larger factor runs fewer of them.
    ``init_min_tri_angle``: the median triangulation angle (degrees) the initial image pair needs;
    COLMAP halves it twice when no pair meets it (16, 8, 4 by default). ``fixed_intrinsics``: bundle
    adjustment keeps every camera's focal length, principal point and distortion (known cameras).
    ``global_ba_refinements``: the most rounds of each global bundle adjustment (adjust,
    re-triangulate, filter; COLMAP repeats them while the model changes, up to 5). ``ba_tolerance``:
    the local and global bundle adjustments stop when an iteration lowers the cost by less than this
    share of it (Ceres' function tolerance; COLMAP's 0 runs on to the gradient tolerance).
    ``local_ba_refinements``: the most rounds of each local bundle adjustment after an image is
    registered (adjust, merge and complete tracks, filter; COLMAP repeats while many observations
    changed, up to 2)."""
    pycolmap = import_pycolmap()
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0
    options.mapper.random_seed = 0
    options.triangulation.random_seed = 0
    e = float(max_error)
    options.mapper.init_max_error = e
    options.mapper.filter_max_reproj_error = e
    options.mapper.abs_pose_max_error = 3.0 * e
    options.triangulation.merge_max_reproj_error = e
    options.triangulation.complete_max_reproj_error = e
    options.ba_global_frames_ratio = options.ba_global_points_ratio = float(global_ba_growth)
    options.mapper.init_min_tri_angle = float(init_min_tri_angle)
    if int(global_ba_refinements) < 1:
        raise ValueError(f"global_ba_refinements must be at least 1, got {global_ba_refinements}")
    options.ba_global_max_refinements = int(global_ba_refinements)
    if int(local_ba_refinements) < 1:
        raise ValueError(f"local_ba_refinements must be at least 1, got {local_ba_refinements}")
    options.ba_local_max_refinements = int(local_ba_refinements)
    if not ba_tolerance >= 0.0:
        raise ValueError(f"ba_tolerance must be at least 0, got {ba_tolerance}")
    options.ba_global_function_tolerance = options.ba_local_function_tolerance = float(ba_tolerance)
    if fixed_intrinsics:
        options.ba_refine_focal_length = options.ba_refine_principal_point = False
        options.ba_refine_extra_params = False
    return options


def global_options(
    fixed_intrinsics: bool = False, tracks_per_view: int | None = None, max_error: float | None = None,
    focal: float | None = None, filter_error: float | None = None,
):
    """pycolmap's global-pipeline options (GLOMAP's own values), seeded. ``tracks_per_view``: the global
    positioning and its bundle adjustment use a subset of the tracks, enough for every image to see at
    least this many (GLOMAP's ``track_required_tracks_per_view``; None: every track), and the
    re-triangulation afterwards brings back the correspondences of all of them. The positioning's
    cost grows with the tracks, and a semi-dense model has many: on a 40-frame sequence of 83 k
    points it took 167 s with every track and 9 s with 1000 per view (docs/logs/sfm/global-mapper-dev.txt).
    ``fixed_intrinsics``: the bundle adjustments keep every camera's intrinsics. ``max_error``: a pixel
    bound for the re-triangulation's merging and completion of tracks and, over ``focal`` (pixels,
    the cameras' prior), for the mapper's track filter, which works in normalised image units (GLOMAP's
    own: 15 px and 0.01); None keeps GLOMAP's. ``filter_error``: the track filter's bound in pixels
    instead of ``max_error`` (over the prior focal length as well; None: ``max_error``)."""
    pycolmap = import_pycolmap()
    options = pycolmap.GlobalPipelineOptions()
    options.random_seed = 0
    options.mapper.random_seed = 0
    options.mapper.rotation_averaging.random_seed = 0
    options.mapper.global_positioning.random_seed = 0
    options.mapper.retriangulation.random_seed = 0
    if tracks_per_view is not None:
        if int(tracks_per_view) < 1:
            raise ValueError(f"tracks_per_view must be at least 1, got {tracks_per_view}")
        options.mapper.track_required_tracks_per_view = int(tracks_per_view)
    if max_error is not None:
        if not (max_error > 0 and focal is not None and focal > 0):
            raise ValueError(f"max_error and focal must be positive, got {max_error} and {focal}")
        options.mapper.retriangulation.merge_max_reproj_error = float(max_error)
        options.mapper.retriangulation.complete_max_reproj_error = float(max_error)
        bound = float(max_error if filter_error is None else filter_error)
        if not bound > 0:
            raise ValueError(f"filter_error must be positive, got {filter_error}")
        options.mapper.max_normalized_reproj_error = bound / float(focal)
    if fixed_intrinsics:
        ba = options.mapper.bundle_adjustment
        ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = False
    return options


def track_roots(pairs: list[tuple[int, int, np.ndarray]], offsets: dict[int, int], total: int) -> np.ndarray:
    """The track of every keypoint: ``(total,)`` the smallest global keypoint index of its connected
    component in the match graph. ``pairs``: ``(image_id0, image_id1, matches (M, 2) keypoint indexes)``;
    ``offsets``: image id -> global index of its first keypoint (the images' keypoints laid end to end)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = [m[:, 0].astype(np.int64) + offsets[a] for a, _, m in pairs]
    cols = [m[:, 1].astype(np.int64) + offsets[b] for _, b, m in pairs]
    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    graph = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(total, total))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1 if total else 0, total, np.int64)
    np.minimum.at(first, label, np.arange(total))
    return first[label]


def verified_pairs(db) -> tuple[list[tuple[int, int, np.ndarray]], list, dict[int, int], int]:
    """The verified pairs of an open pycolmap ``Database``: ``(pairs, geometries, offsets, total)`` with
    ``pairs`` ``(image_id0, image_id1, inlier matches (M, 2))``, their two-view geometries, and the
    images' keypoints laid end to end in image-id order (``offsets``: image id -> global index of its
    first keypoint; ``total``: all keypoints), as :func:`track_roots` takes them."""
    pycolmap = import_pycolmap()
    pair_ids, geometries = db.read_two_view_geometries()
    offsets, total = {}, 0
    for iid in sorted(int(im.image_id) for im in db.read_all_images()):
        offsets[iid], total = total, total + int(db.num_keypoints_for_image(iid))
    pairs = []
    for pid, geometry in zip(pair_ids, geometries, strict=True):
        a, b = (int(i) for i in pycolmap.pair_id_to_image_pair(pid))
        pairs.append((a, b, np.asarray(geometry.inlier_matches).reshape(-1, 2)))
    return pairs, list(geometries), offsets, total


def subset_tracks_database(database_path: str | Path, output_path: str | Path, share: float,
                           seed: int = 0) -> tuple[int, int]:
    """A copy of a verified database whose two-view geometries keep only the inlier matches of a random
    ``share`` of the tracks (connected components of the inlier matches, :func:`track_roots`), drawn
    with ``seed``: every match of a kept track stays, so the mapper sees whole tracks, fewer of them.
    Cameras, images and keypoints are the original's, so a model mapped on the copy fits the original
    database (:func:`run_mapping`'s ``map_share``). Returns ``(inlier matches kept, inlier matches)``."""
    pycolmap = import_pycolmap()
    if not 0.0 < share <= 1.0:
        raise ValueError(f"share must lie in (0, 1], got {share}")
    output_path = Path(output_path)
    shutil.copyfile(database_path, output_path)
    db = pycolmap.Database.open(str(output_path))
    try:
        pairs, geometries, offsets, total = verified_pairs(db)
        roots = track_roots(pairs, offsets, total)
        chosen = np.random.default_rng(seed).random(total) < share  # drawn per track root
        kept = 0
        for (a, b, m), geometry in zip(pairs, geometries, strict=True):
            keep = chosen[roots[m[:, 0].astype(np.int64) + offsets[a]]]
            geometry.inlier_matches = np.ascontiguousarray(m[keep], dtype=np.uint32)
            db.delete_two_view_geometry(a, b)
            db.write_two_view_geometry(a, b, geometry)
            kept += int(keep.sum())
    finally:
        db.close()
    return kept, sum(len(m) for _, _, m in pairs)


def run_mapping(
    database_path: str | Path,
    image_dir: str | Path,
    output_dir: str | Path,
    min_model_size: int | None = None,
    num_threads: int = -1,
    max_error: float = 4.0,
    global_ba_growth: float = COLMAP_GLOBAL_BA_GROWTH,
    init_min_tri_angle: float = COLMAP_INIT_MIN_TRI_ANGLE,
    fixed_intrinsics: bool = False,
    release_intrinsics: bool = False,
    global_ba_refinements: int = COLMAP_GLOBAL_BA_REFINEMENTS,
    ba_tolerance: float = 0.0,
    mapper: str = "incremental",
    tracks_per_view: int | None = None,
    global_filter_error: float | None = None,
    map_share: float | None = None,
    ba_strategy: str = "lm",
    ba_gauge: str = "two-cameras",
    local_ba_refinements: int = COLMAP_LOCAL_BA_REFINEMENTS,
) -> ReconstructionSummary:
    """Incremental or global mapping (``mapper``, one of :data:`MAPPERS`); models are written to
    ``output_dir/0``, ``1``, ... (largest first).

    ``min_model_size`` defaults to ``min(10, number of images)`` so that small scenes still count.
    ``num_threads``: COLMAP's threads (-1: all). ``max_error``, ``global_ba_growth``,
    ``init_min_tri_angle``, ``fixed_intrinsics``, ``global_ba_refinements``, ``ba_tolerance``,
    ``local_ba_refinements``: see :func:`mapping_options` (the tolerance also holds for the release's
    adjustment, with ``ba_strategy`` and ``ba_gauge``: :func:`~affineformer.sfm.refine.bundle_adjust`'s).
    ``release_intrinsics``: map with the database's intrinsics fixed (without EXIF, COLMAP's prior
    focal length, 1.2 x the larger image side), then give every model one bundle adjustment with them
    free (``reconstruct --map-prior-intrinsics``): a focal length estimated while few views are registered
    can drift far on footage of small rotation, and the model built on it does not recover.

    ``mapper="global"``: :func:`global_options` (``tracks_per_view``, ``fixed_intrinsics``,
    ``max_error`` and ``global_filter_error`` over the cameras' mean prior focal length, ``num_threads``
    and the seed; the incremental mapper's growth factors and initial angle do not apply).

    ``map_share`` (incremental mapper; None or 1: off): map on a copy of the database that keeps a
    random share of the tracks (:func:`subset_tracks_database`), then triangulate every track of the
    full database into each model's poses and bundle-adjust it (``pycolmap.triangulate_points``, COLMAP's
    point triangulator, with the same options), as GLOMAP's ``tracks_per_view`` does for the global
    mapper: the mapper's bundle adjustments cost what their observations cost, and a semi-dense
    database holds several times the tracks that registering its images needs.
    """
    pycolmap = import_pycolmap()
    if mapper not in MAPPERS:
        raise ValueError(f"mapper must be one of {MAPPERS}, got {mapper!r}")
    database_path, output_dir = Path(database_path), Path(output_dir)
    db = pycolmap.Database.open(str(database_path))
    try:
        num_images = int(db.num_images())
        # the global mapper's pixel bounds go through the prior focal length; the incremental one needs none
        focal = (float(np.mean([c.mean_focal_length() for c in db.read_all_cameras()] or [1.0]))
                 if mapper == "global" else None)
    finally:
        db.close()
    fixed = fixed_intrinsics or release_intrinsics
    if mapper == "global":
        options = global_options(fixed, tracks_per_view, max_error, focal, global_filter_error)
    else:
        options = mapping_options(max_error, global_ba_growth, init_min_tri_angle, fixed,
                                  global_ba_refinements, ba_tolerance, local_ba_refinements)
    options.min_model_size = int(min_model_size or max(2, min(10, num_images)))
    options.num_threads = int(num_threads)

    output_dir.parent.mkdir(parents=True, exist_ok=True)
    work = unique_temp_path(output_dir)
    work.mkdir()
    subset = map_share is not None and map_share < 1.0 and mapper == "incremental"
    try:
        run = pycolmap.global_mapping if mapper == "global" else pycolmap.incremental_mapping
        mapped_on = database_path
        if subset:
            mapped_on = work / "subset.db"
            subset_tracks_database(database_path, mapped_on, float(map_share))
        models = run(str(mapped_on), str(image_dir), str(work), options)
        if subset:  # every track of the full database, into the poses mapped on the subset
            (work / "triangulated").mkdir()
            models = {k: pycolmap.triangulate_points(rec, str(database_path), str(image_dir),
                                                     str(work / "triangulated"), True, options, not fixed)
                      for k, rec in models.items()}
        ranked = sorted(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()), reverse=True)
        if release_intrinsics and not fixed_intrinsics:
            from .refine import adjustment_options, bundle_adjust

            for rec in ranked:
                bundle_adjust(rec, adjustment_options(tolerance=ba_tolerance, strategy=ba_strategy), ba_gauge)
        staged = work / "models"
        staged.mkdir()
        for k, rec in enumerate(ranked):
            (staged / str(k)).mkdir()
            rec.write(str(staged / str(k)))
        if output_dir.exists():
            shutil.rmtree(output_dir)
        os.replace(staged, output_dir)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    prior = release_intrinsics and not fixed_intrinsics
    if not ranked:
        return ReconstructionSummary(num_images, 0, 0, float("nan"), 0, None, float(init_min_tri_angle),
                                     prior, mapper=mapper)
    best = ranked[0]
    return ReconstructionSummary(
        num_images=num_images,
        num_registered=int(best.num_reg_images()),
        num_points3D=int(best.num_points3D()),
        mean_reprojection_error=float(best.compute_mean_reprojection_error()),
        num_models=len(ranked),
        path=output_dir / "0",
        init_min_tri_angle=float(init_min_tri_angle),
        prior_intrinsics=prior,
        mapper=mapper,
    )
