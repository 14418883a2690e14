"""Multi-view keypoint refinement of a reconstruction (issue 19; the idea of Detector-Free SfM, He et
al. CVPR 2024, with this model's own learned refiner).

Semi-dense matches depend on the pair: the same 3D point lands on slightly different pixels in each
pair, and the 1 px merge of :mod:`.merge` leaves tracks whose observations disagree by a pixel or
so. After the first reconstruction every track gets a *reference* observation (its smallest
reprojection error), and every other observation of the track is moved to where the reference's
content appears in that view: the refiner of the network (:class:`affineformer.model.refinement`,
the same one that refines each pair's coarse matches, trained on exactly this question: where does
the source window's centre lie in the target window) compares the reference's fine (1/2) feature
window with a window of the other view around the current keypoint, for ``fine_iterations`` passes.
The fine features are the backbone's, one map per image, so no pair is matched again. Bundle
adjustment (pycolmap) then moves points and cameras to the refined observations.

Decisions: the refiner, not a raw correlation, because the raw backbone features are not trained to
be compared directly and the refiner is; the reference is the observation of smallest reprojection
error after the first bundle adjustment, and it stays where it is (moving every view towards a
common anchor is what makes the track consistent); an observation the refiner moves by more than
:data:`MAX_SHIFT_PX` is left unchanged (a refiner window that sees something else).
"""

from __future__ import annotations

from collections import OrderedDict, defaultdict
from dataclasses import dataclass

import numpy as np

from .database import COLMAP_OFFSET  # COLMAP's pixel origin is the first pixel's corner, ours its centre

#: An observation moved farther than this (pixels of the original image) keeps its position.
MAX_SHIFT_PX = 4.0
#: Triangulation angle (degrees) below which the filter after refinement drops a 3D point: COLMAP's
#: mapper filter's own value.
FILTER_MIN_TRI_ANGLE = 1.5
#: Fine maps kept at a time by :func:`refine_reconstruction` (fp32, 20 MB each for a 640x480 image and
#: the light model); the pairs are visited in image order, so larger models recompute few maps.
MAX_MAPS = 64
#: Images sharing at least this many 3D points count as covisible for :func:`extend_tracks`.
MIN_COVISIBLE = 50


@dataclass
class RefinementStats:
    """Tracks and observations seen, observations moved and their median shift (pixels), all of the
    last round, and the mean reprojection error before the first and after the last bundle
    adjustment."""

    tracks: int
    observations: int
    moved: int
    median_shift_px: float
    reprojection_before: float
    reprojection_after: float
    added: int = 0  # observations added by extend_tracks in the last round


def refine_to_reference(model, feat_ref, feat_tgt, pts_ref, pts_tgt, iterations: int | None = None):
    """Where the content at ``pts_ref`` ``(K, 2)`` (network pixels of the reference image, fine map
    ``feat_ref`` ``(1, Cf, H2, W2)``) lies in the target image (fine map ``feat_tgt``), starting from
    ``pts_tgt`` ``(K, 2)``: ``iterations`` passes of the model's refiner (default: the model's
    ``fine_iterations``), under the caller's autocast (the fine maps' precision). Returns ``(K, 2)``
    float32 network pixels of the target."""
    import torch

    from ..geometry import no_autocast

    n = model.config.fine_iterations if iterations is None else int(iterations)
    pts_ref = torch.as_tensor(pts_ref, dtype=torch.float32, device=feat_ref.device)
    x = torch.as_tensor(pts_tgt, dtype=torch.float32, device=feat_ref.device)
    if len(x) == 0:
        return x
    b = torch.zeros(len(x), dtype=torch.long, device=x.device)
    source = model.refiner.source(feat_ref, b, pts_ref)
    for _ in range(n):
        step = model.refiner.offset(source, feat_tgt, b, x)
        with no_autocast(x.device):
            x = x + model.fine_radius_px * step.float()
    return x


def fine_map(model, image: np.ndarray, device, precision: str):
    """The backbone's fine map ``(1, Cf, H2, W2)`` of one ``(H, W)`` image at network resolution (the
    image zero-padded as the model pads it)."""
    import torch

    from ..model.affineformer import pad_image
    from ..runtime import autocast

    t = torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None, None].to(device)
    with torch.inference_mode(), autocast(precision, device):
        padded, _ = pad_image(t, None)
        _, f = model.backbone(padded)
    return f


def project(rec, iid: int, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points ``xyz`` ``(K, 3)`` in registered image ``iid`` of ``rec``: COLMAP pixels ``(K, 2)``
    (cheirality not checked) and depths ``(K,)``, in one batched projection."""
    im = rec.images[iid]
    T = np.asarray(im.cam_from_world().matrix(), np.float64)  # (3, 4)
    local = np.asarray(xyz, np.float64).reshape(-1, 3) @ T[:, :3].T + T[:, 3]
    if len(local) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    cam = rec.cameras[im.camera_id]
    return np.asarray(cam.img_from_cam(local, check_cheirality=False), np.float64), local[:, 2]


def track_table(rec) -> dict[int, list[tuple[int, int]]]:
    """3D point id -> its observations ``(image_id, point2D_idx)``, the reference (smallest reprojection
    error) first, for the points of ``rec`` (pycolmap Reconstruction) with at least two observations.

    The reprojection errors are computed per image in one batched projection (not per observation:
    a 40-frame semi-dense model holds about 400 k observations)."""
    errors: dict[tuple[int, int], float] = {}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        idxs = [int(i) for i in im.get_observation_point2D_idxs()]
        if not idxs:
            continue
        points2D = im.points2D
        obs = [points2D[i] for i in idxs]
        xy = np.array([o.xy for o in obs], np.float64)
        proj, _ = project(rec, iid, np.array([rec.points3D[o.point3D_id].xyz for o in obs], np.float64))
        errors.update(zip(((iid, i) for i in idxs), np.linalg.norm(proj - xy, axis=1).tolist(), strict=True))
    tracks = {}
    for pid in sorted(rec.points3D):
        obs = [(int(e.image_id), int(e.point2D_idx)) for e in rec.points3D[pid].track.elements]
        if len(obs) < 2:
            continue
        k = int(np.argmin([errors.get(o, np.inf) for o in obs]))
        tracks[int(pid)] = [obs[k]] + obs[:k] + obs[k + 1:]
    return tracks


#: the gauges of :func:`bundle_adjust` (``reconstruct --ba-gauge``): "two-cameras" holds the first
#: camera's pose and the second's distance to it, as COLMAP's own bundle-adjustment controller does;
#: "free" holds nothing, and the solver's damping takes care of the seven free directions (a
#: similarity of the whole model, which no relative pose or reprojection sees).
GAUGES = ("two-cameras", "free")
#: the trust-region strategies of :func:`adjustment_options` (``reconstruct --ba-strategy``): Ceres'
#: Levenberg-Marquardt (COLMAP's) and its dogleg.
STRATEGIES = ("lm", "dogleg")


def adjustment_options(
    report: bool = False, fixed_intrinsics: bool = False, tolerance: float = 0.0, strategy: str = "lm"
):
    """pycolmap's bundle-adjustment options: the solver's report printed when ``report``; every
    camera's intrinsics kept when ``fixed_intrinsics`` (known cameras). ``tolerance``: the solver
    stops when an iteration lowers the cost by less than this share of it (Ceres'
    ``function_tolerance``; COLMAP's 0 runs on until the gradient tolerance or 100 iterations;
    ``reconstruct --ba-tolerance``). ``strategy``: the trust region, one of :data:`STRATEGIES`
    (``reconstruct --ba-strategy``)."""
    import pycolmap

    if not tolerance >= 0.0:
        raise ValueError(f"bundle-adjustment tolerance must be at least 0, got {tolerance}")
    if strategy not in STRATEGIES:
        raise ValueError(f"bundle-adjustment strategy must be one of {STRATEGIES}, got {strategy!r}")
    options = pycolmap.BundleAdjustmentOptions()
    options.print_summary = report
    solver = options.ceres.solver_options
    solver.function_tolerance = float(tolerance)
    kinds = type(solver.trust_region_strategy_type)
    solver.trust_region_strategy_type = kinds.DOGLEG if strategy == "dogleg" else kinds.LEVENBERG_MARQUARDT
    if fixed_intrinsics:
        options.refine_focal_length = options.refine_principal_point = options.refine_extra_params = False
    return options


def bundle_adjust(rec, options, gauge: str = "two-cameras"):
    """One bundle adjustment of every registered image and 3D point of ``rec`` (pycolmap Reconstruction,
    in place) with ``options`` (:func:`adjustment_options`) and the gauge ``gauge`` of :data:`GAUGES`
    (``reconstruct --ba-gauge``); returns pycolmap's solver summary.

    With "two-cameras" this is ``pycolmap.bundle_adjustment``: COLMAP's controller drops the
    observations behind their cameras, adjusts with that gauge and updates the points' errors; the
    same steps run here through pycolmap's adjuster, so that the gauge is a choice. Why "free"
    (docs/design.md "SfM defaults", round 21): after the track refinement the mapped model's shared
    focal length can be far off (on a street sequence 307 px mapped, 507 px true), and with two
    cameras held Levenberg-Marquardt crawls along the focal length's valley (100 iterations, still
    27 px short); with nothing held it converges in 77 iterations, the dogleg in 35, at the same
    optimum (COLMAP's controller notes that leaving the gauge free looked faster). The log level is
    restored after the call: pycolmap 4.2 resets it to INFO, after which a ``reconstruct --quiet``
    run would print every later stage's log and solver report."""
    import pycolmap

    if gauge not in GAUGES:
        raise ValueError(f"bundle-adjustment gauge must be one of {GAUGES}, got {gauge!r}")
    level = pycolmap.logging.minloglevel
    try:
        pycolmap.ObservationManager(rec).filter_observations_with_negative_depth()
        config = pycolmap.BundleAdjustmentConfig()
        for iid in rec.reg_image_ids():
            config.add_image(iid)
        if gauge == "two-cameras":
            config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
        summary = pycolmap.create_default_bundle_adjuster(options, config, rec).solve()
        rec.update_point_3d_errors()
    finally:
        pycolmap.logging.minloglevel = level
    return summary


#: the robust losses of :func:`robust_adjust` (pycolmap's ``LossFunctionType`` names, lower case)
ROBUST_LOSSES = ("cauchy", "soft_l1", "huber")


def robust_adjust(
    rec, loss: str, scale: float, report: bool = False, fixed_intrinsics: bool = False, num_threads: int = -1,
    tolerance: float = 0.0, strategy: str = "lm", gauge: str = "two-cameras",
) -> None:
    """One bundle adjustment of ``rec`` (pycolmap Reconstruction, in place) with a robust ``loss`` of
    :data:`ROBUST_LOSSES` at ``scale`` pixels instead of the squared loss: residuals well beyond the
    scale pull far less, so a few wrong observations of a track bend the model less
    (``reconstruct --final-robust``; docs/design.md "SfM defaults", round 16). ``num_threads``: the
    solver's (-1: all). ``tolerance``, ``strategy``: :func:`adjustment_options`'; ``gauge``:
    :func:`bundle_adjust`'s."""
    import pycolmap

    if loss not in ROBUST_LOSSES or not scale > 0:
        raise ValueError(f"robust loss not one of {ROBUST_LOSSES} or scale not positive: {loss}:{scale}")
    options = adjustment_options(report, fixed_intrinsics, tolerance, strategy)
    options.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, loss.upper())
    options.ceres.loss_function_scale = float(scale)
    options.ceres.solver_options.num_threads = int(num_threads)
    bundle_adjust(rec, options, gauge)


def filter_and_adjust(
    rec, max_error: float, report: bool = False, fixed_intrinsics: bool = False, passes: int = 1,
    tolerance: float = 0.0, strategy: str = "lm", gauge: str = "two-cameras",
) -> int:
    """COLMAP's outlier filter at ``max_error`` pixels (every 3D point loses its observations
    reprojected farther, and points left with fewer than two or a triangulation angle below
    :data:`FILTER_MIN_TRI_ANGLE` go), then a bundle adjustment of ``rec`` (pycolmap Reconstruction,
    in place; :func:`adjustment_options`); ``passes`` times, stopping early after a pass that
    removes nothing (each adjustment moves the model, and more observations can cross the bound).
    ``tolerance``, ``strategy``: :func:`adjustment_options`'; ``gauge``: :func:`bundle_adjust`'s.
    Returns the observations removed in all."""
    import pycolmap

    def observations() -> int:
        return sum(p.track.length() for p in rec.points3D.values())

    first = count = observations()
    for k in range(max(1, int(passes))):
        pycolmap.ObservationManager(rec).filter_all_points3D(float(max_error), FILTER_MIN_TRI_ANGLE)
        if k > 0 and observations() == count:
            break  # nothing crossed the bound since the last adjustment: that model stands
        bundle_adjust(rec, adjustment_options(report, fixed_intrinsics, tolerance, strategy), gauge)
        count = observations()
    return first - count


def refine_reconstruction(
    rec, matcher, image_dir, rounds: int = 1, max_shift: float = MAX_SHIFT_PX, max_error: float | None = None,
    extend: bool = False, extend_views: int | None = None, passes: int | None = None,
    fixed_intrinsics: bool = False, tolerance: float = 0.0, strategy: str = "lm", gauge: str = "two-cameras",
) -> RefinementStats:
    """Refine the observations of ``rec`` (pycolmap Reconstruction, modified in place) with the
    ``matcher``'s network (:class:`affineformer.Matcher`: its loading, resizing and precision), then
    bundle-adjust; ``rounds`` times. ``image_dir``: the folder the reconstruction's image names are
    relative to. ``max_shift``: observations the refiner moves farther keep their place.
    ``max_error``: if given, after each round's bundle adjustment the 3D points with an observation
    off by more than this (pixels) lose it, as the mapper's filter does, and the adjustment runs again
    (the coarse reconstruction was mapped with a looser bound than the refined one should keep).
    ``extend``: after each round, :func:`extend_tracks` (needs ``max_error``), then bundle adjustment,
    the filter and bundle adjustment again; ``extend_views``: its ``max_views``. ``passes``: refiner passes
    per observation (None: the model's ``fine_iterations``). ``fixed_intrinsics``: every bundle adjustment
    keeps the cameras' intrinsics (known cameras). ``tolerance``, ``strategy``, ``gauge``: every bundle
    adjustment's (:func:`adjustment_options`, :func:`bundle_adjust`)."""
    from pathlib import Path

    import pycolmap
    import torch

    from ..io import network_to_original
    from ..model.sampling import window_ready
    from ..runtime import autocast

    if extend and max_error is None:
        raise ValueError("extending tracks needs max_error")
    model = matcher.model
    names = {iid: rec.images[iid].name for iid in rec.reg_image_ids()}
    loaded = {iid: matcher.load(Path(image_dir) / name, name) for iid, name in names.items()}
    maps: OrderedDict[int, object] = OrderedDict()  # the MAX_MAPS most recently used fine maps

    def fmap(iid: int):
        if iid in maps:
            maps.move_to_end(iid)
        else:
            if len(maps) >= MAX_MAPS:
                maps.popitem(last=False)
            # fp32 and channels-last (model.sampling.window_ready): every map is read many times; the
            # values are the network's
            maps[iid] = window_ready(fine_map(model, loaded[iid].image, matcher.device, matcher.precision))
        return maps[iid]

    def to_net(iid: int, xy: np.ndarray) -> np.ndarray:
        s = np.asarray(loaded[iid].scale, np.float64)
        return (np.asarray(xy, np.float64) - COLMAP_OFFSET + 0.5) / s - 0.5

    def refined(ref_iid: int, iid: int, ref_xy: np.ndarray, start_xy: np.ndarray):
        """Where ``ref_xy`` (COLMAP pixels of ``ref_iid``) lies in ``iid``, from ``start_xy``: the
        refined COLMAP pixels ``(K, 2)`` and whether each lies inside the image."""
        with torch.inference_mode(), autocast(matcher.precision, matcher.device):
            new = refine_to_reference(model, fmap(ref_iid), fmap(iid), to_net(ref_iid, ref_xy),
                                      to_net(iid, start_xy), passes).float().cpu().numpy()
        new = network_to_original(new, loaded[iid].scale).astype(np.float64) + COLMAP_OFFSET
        w, h = loaded[iid].original_size
        inside = np.isfinite(new).all(1) & (new[:, 0] >= 0) & (new[:, 0] <= w) & (new[:, 1] >= 0)
        return new, inside & (new[:, 1] <= h)

    # the solver's report ignores the log level that `reconstruct --quiet` sets (and a call of the
    # extension resets that level): print it only when the caller logs at INFO
    report = pycolmap.logging.minloglevel <= 0

    def adjust() -> None:
        bundle_adjust(rec, adjustment_options(report, fixed_intrinsics, tolerance, strategy), gauge)
        if max_error is not None:
            filter_and_adjust(rec, max_error, report, fixed_intrinsics, tolerance=tolerance,
                              strategy=strategy, gauge=gauge)

    before = float(rec.compute_mean_reprojection_error())
    shifts: list[float] = []
    n_tracks = n_obs = moved = added = 0
    for _ in range(max(1, int(rounds))):
        shifts, moved = [], 0  # the statistics are the last round's
        tracks = track_table(rec)
        n_tracks, n_obs = len(tracks), sum(len(t) for t in tracks.values())
        # group the non-reference observations by (reference image, target image)
        groups: dict[tuple[int, int], list[tuple[int, int, int]]] = defaultdict(list)
        for t in tracks.values():
            ref_iid, ref_idx = t[0]
            for iid, idx in t[1:]:
                groups[(ref_iid, iid)].append((ref_idx, iid, idx))
        for (ref_iid, iid), items in sorted(groups.items()):  # by image pair: few maps in use at a time
            ref_points, tgt_points = rec.images[ref_iid].points2D, rec.images[iid].points2D
            ref_xy = np.array([ref_points[r].xy for r, _, _ in items])
            tgt_xy = np.array([tgt_points[i].xy for _, _, i in items])
            new, inside = refined(ref_iid, iid, ref_xy, tgt_xy)
            shift = np.linalg.norm(new - tgt_xy, axis=1)
            ok = (shift <= max_shift) & inside
            points2D = rec.images[iid].points2D
            for (_, _, idx), xy, good in zip(items, new, ok, strict=True):
                if good:
                    points2D[idx].xy = xy
            moved += int(ok.sum())
            shifts += shift[ok].tolist()
        adjust()
        if extend:
            added = extend_tracks(rec, refined, float(max_error), max_views=extend_views)
            adjust()
    return RefinementStats(
        n_tracks, n_obs, moved, float(np.median(shifts)) if shifts else 0.0, before,
        float(rec.compute_mean_reprojection_error()), added,
    )


def covisible_images(rec, min_shared: int = MIN_COVISIBLE) -> dict[int, set[int]]:
    """Registered image id -> the other registered images that share at least ``min_shared`` 3D points
    with it (the view graph of the model)."""
    from scipy import sparse

    ids = sorted(int(i) for i in rec.reg_image_ids())
    col = {iid: k for k, iid in enumerate(ids)}
    rows, cols = [], []
    for k, pid in enumerate(rec.point3D_ids()):
        for e in rec.points3D[pid].track.elements:
            if int(e.image_id) in col:
                rows.append(col[int(e.image_id)])
                cols.append(k)
    shape = (len(ids), max(cols, default=-1) + 1)
    m = sparse.csr_matrix((np.ones(len(rows), np.float32), (rows, cols)), shape=shape)
    shared = (m @ m.T).toarray()
    return {a: {ids[j] for j in np.flatnonzero(shared[i] >= min_shared) if j != i} for i, a in enumerate(ids)}


def extend_tracks(
    rec, refined, max_error: float, min_shared: int = MIN_COVISIBLE, max_views: int | None = None
) -> int:
    """Add observations to the tracks of ``rec`` in the views that see their point but never matched it.

    A semi-dense track spans only the pairs of the image whose coarse grid it started on (with
    ``sequential:5`` at most six frames), so its triangulation angles stay small when the camera moves
    slowly. For every track, in each image covisible with its reference view (:func:`covisible_images`)
    that the track lacks and where its point projects in front of the camera and inside the image,
    the refiner looks for the reference's content starting at the projection (``refined``, as in
    :func:`refine_reconstruction`); the observation is added where it finds it within ``max_error``
    pixels of the projection (appearance and geometry agree: the test of COLMAP's track completion,
    ``complete_max_reproj_error``, with the refiner in place of a stored match) and where refining the
    found content back into the reference view lands within ``max_error`` of the reference point (a
    cycle check against occluded or ambiguous views, where a refiner that does not see its content
    may stay near its start). ``max_views``: at most this many candidate views per track, those whose
    camera centres lie farthest from the reference view's (the widest triangulation angles; the
    refiner's cost grows with the candidates); None: every covisible view. Returns how many
    observations were added.
    """
    import pycolmap

    neighbours = covisible_images(rec, min_shared)
    centre = {iid: np.asarray(rec.images[iid].projection_center(), np.float64) for iid in neighbours}
    farthest_first = {ref: sorted(views, key=lambda j: (-float(np.linalg.norm(centre[j] - centre[ref])), j))
                      for ref, views in neighbours.items()}
    limit = len(neighbours) if max_views is None else int(max_views)
    # (reference image, target image) -> [(point id, reference point2D index)]
    groups: dict[tuple[int, int], list[tuple[int, int]]] = defaultdict(list)
    for pid, t in track_table(rec).items():
        (ref_iid, ref_idx), seen = t[0], {iid for iid, _ in t}
        for iid in [v for v in farthest_first.get(ref_iid, ()) if v not in seen][:limit]:
            groups[(ref_iid, iid)].append((pid, ref_idx))
    added = 0
    for (ref_iid, iid), items in sorted(groups.items()):  # by image pair, as refine_reconstruction
        im = rec.images[iid]
        cam = rec.cameras[im.camera_id]
        proj, depth = project(rec, iid, np.array([rec.points3D[pid].xyz for pid, _ in items], np.float64))
        inside = (depth > 1e-6) & np.isfinite(proj).all(1)
        inside &= (proj[:, 0] >= 0) & (proj[:, 0] <= cam.width)
        inside &= (proj[:, 1] >= 0) & (proj[:, 1] <= cam.height)
        if not inside.any():
            continue
        sel = np.flatnonzero(inside)
        ref_points = rec.images[ref_iid].points2D
        ref_xy = np.array([ref_points[items[k][1]].xy for k in sel])
        new, ok = refined(ref_iid, iid, ref_xy, proj[sel])
        ok &= np.linalg.norm(new - proj[sel], axis=1) <= max_error
        if ok.any():  # and back: the target's content there must lead to the reference point again
            back, ok_back = refined(iid, ref_iid, new[ok], ref_xy[ok])
            ok[ok] = ok_back & (np.linalg.norm(back - ref_xy[ok], axis=1) <= max_error)
        points2D = im.points2D
        for k, xy in zip(sel[ok], new[ok], strict=True):
            idx = len(points2D)
            points2D.append(pycolmap.Point2D(xy))
            rec.add_observation(items[k][0], pycolmap.TrackElement(iid, idx))
            added += 1
    return added
