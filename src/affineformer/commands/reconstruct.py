"""``affineformer reconstruct``: match image pairs, build a COLMAP database and run incremental SfM."""

from __future__ import annotations

import argparse
import math

EPILOG = """\
examples:
  affineformer reconstruct images/ out/                        # exhaustive pairs, then mapping
  affineformer reconstruct images/ out/ --pairs sequential:5   # video: each frame with the next 5
  affineformer reconstruct images/ out/ --pairs pairs.txt      # your own "name0 name1" lines

  # split the matching over 4 jobs (same options everywhere), then merge and map:
  affineformer reconstruct images/ out/ --shard 0/4   (... 1/4, 2/4, 3/4)
  affineformer reconstruct images/ out/ --merge

Per-pair matches are cached in OUTPUT_DIR/matches/, so an interrupted run resumes where it stopped.
Writes OUTPUT_DIR/database.db (COLMAP) and OUTPUT_DIR/sparse/0 (the largest model; sparse/1, ...
for the others). Needs pycolmap (pip install 'affineformer[sfm]').
"""


#: ``reconstruct``'s confidence floor (docs/design.md "SfM defaults": +15.1 pooled AUC@5 on the
#: validation sequences; the sky matches that bent outdoor reconstructions lie below it).
MIN_CONFIDENCE = 0.8
#: ``reconstruct``'s pixel error bound for COLMAP (``sfm.database.mapping_options``): 1 px, against
#: COLMAP's SIFT-tuned 4 (docs/design.md "SfM defaults", rounds 3 and 4: pooled AUC@5 on the validation
#: sequences 68.5 at 4 px, 95.1 at 1.5 px, 97.9 at 1 px with one round of track refinement).
MAX_ERROR = 1.0
#: keep every N-th coarse cell of each first image (``sfm.merge.stride_subsample``): 1, all (docs/design.md
#: "SfM defaults": round 5 adopted 2 for speed on a room and a street; round 7, with plazas and more
#: streets, undid it: pooled AUC@5 63.2 -> 85.4 at 1).
KEYPOINT_STRIDE = 1
#: the incremental mapper's growth factor between global bundle adjustments
#: (``sfm.database.mapping_options``; COLMAP's is 1.1): 2 (docs/design.md "SfM defaults", round 8: the
#: same pooled AUC@5 on the validation sequences, 85.4 -> 85.5, in 15 % less time end to end).
GLOBAL_BA_GROWTH = 2.0
#: the most rounds (adjust, re-triangulate, filter) of each of the mapper's global bundle adjustments
#: (``sfm.database.mapping_options``; COLMAP's is 5): 1, with ``BA_TOLERANCE`` below (docs/design.md
#: "SfM defaults", round 17's second try: pooled AUC@5 99.3 -> 99.4 on three validation sequences in
#: 17 % less time end to end).
GLOBAL_BA_REFINEMENTS = 1
#: extend the refined tracks into covisible views by default (``sfm.refine.extend_tracks``; docs/design.md
#: "SfM defaults", round 7's combination: pooled AUC@5 85.4 -> 87.3 on the validation sequences).
EXTEND_TRACKS = True
#: rounds of multi-view track refinement by default (round 4; with ``--backend torch`` only).
REFINE_TRACKS = 1
#: the track extension tries at most this many views per track, those farthest from its reference
#: (0: every covisible view); docs/design.md "SfM defaults", round 9: 4, pooled AUC@5 97.8 -> 97.7 on six
#: validation sequences in 41 % less time end to end; round 10 kept it (every view +0.21 on ten); round 23:
#: 2, with ``REFINE_PASSES`` and the free gauge and dogleg below (pooled AUC@5 97.9 -> 98.2 on three
#: validation sequences in 18 % less time end to end).
EXTEND_VIEWS = 2
#: the refiner's passes per observation in the track refinement and extension (0: the weights' own
#: ``fine_iterations``, 4 for the shipped file, as in matching): 2 (docs/design.md "SfM defaults", round 23).
REFINE_PASSES = 2
#: where the mapping registers nothing, map once more with the initial pair's triangulation-angle
#: bound started at this many degrees instead of COLMAP's 16 (the mapper halves it to 2 and 1);
#: docs/design.md "SfM defaults", low parallax: room-779 (about 2 degrees between the frames of a pair)
#: registers nothing at COLMAP's last 4 degrees, and all 40 with this retry (AUC@5 98.9, SIFT 92.2).
RETRY_INIT_ANGLE = 4.0
#: after the track refinement and extension, filter the observations at this bound (px) and bundle-adjust
#: once more (``sfm.refine.filter_and_adjust``); 0: off. It applies where the refinement runs and the
#: bound is within ``--max-error`` (docs/design.md "SfM defaults": round 11 introduced it, round 16 made
#: it a default with the two below: pooled AUC@5 97.7 -> 98.4 on four validation sequences).
FINAL_MAX_ERROR = 0.3
#: passes of that filter and adjustment (each adjustment moves the model, and more observations can
#: cross the bound; the passes stop early when one removes nothing; docs/design.md "SfM defaults",
#: rounds 13 and 16).
FINAL_PASSES = 3
#: before that filter, one bundle adjustment of the final model with this robust loss and scale (px),
#: ``(loss, scale)``; ``()``: off. It applies where the refinement runs (docs/design.md "SfM defaults",
#: round 16).
FINAL_ROBUST: tuple[str, float] | tuple[()] = ("cauchy", 0.25)
#: every bundle adjustment (the mapper's local and global ones, the track refinement's and extension's,
#: the final stages') stops when an iteration lowers the cost by less than this share (Ceres' function
#: tolerance; 0: COLMAP's, which runs on to the gradient tolerance or 100 iterations): 1e-6, Ceres' own
#: default (docs/design.md "SfM defaults", round 17's second try, with ``GLOBAL_BA_REFINEMENTS`` 1).
BA_TOLERANCE = 1e-6
#: Matching processes where ``--jobs`` is left at 0 on a CPU (torch backend): on 2 cores, two processes
#: of one thread match x1.12 the pairs per second of one process of two threads, their start included
#: (``benchmarks/match_processes.py``, 2026-12-24; the same matches to the bit): no thread waits on the
#: other within an operation of a pair's small tensors (docs/design.md "Matching in processes").
MATCH_JOBS = 2
#: ...and only with at least this many pairs per process to match (a process costs a few seconds to
#: start and load the model).
MIN_PAIRS_PER_JOB = 8
#: the trust-region strategy (``sfm.refine.STRATEGIES``) and the gauge (``sfm.refine.GAUGES``) of the
#: bundle adjustments after the mapping (the track refinement's and extension's, the final stages', the
#: release of prior intrinsics; the mapper's own stay COLMAP's): the dogleg with nothing held, where
#: COLMAP's Levenberg-Marquardt with two cameras held crawled along the shared focal length's valley
#: (docs/design.md "SfM defaults", rounds 21 and 22 failed them alone, round 23 adopted them with
#: ``EXTEND_VIEWS`` 2 and ``REFINE_PASSES`` 2; ``--ba-gauge two-cameras --ba-strategy lm`` is COLMAP's).
BA_STRATEGY = "dogleg"
BA_GAUGE = "free"
#: the incremental mapper's first bound on the initial pair's median triangulation angle (degrees; the
#: mapper halves it twice where no pair meets it, each failed search a pass over the pairs): COLMAP's 16.
INIT_ANGLE = 16.0
#: the most rounds of each of the incremental mapper's local bundle adjustments (``sfm.database``'s
#: ``mapping_options``): COLMAP's 2.
LOCAL_BA_REFINEMENTS = 2
#: the mapper (``sfm.database.MAPPERS``): COLMAP's incremental one.
MAPPER = "incremental"
#: with ``--mapper global``: the global positioning uses enough tracks for every image to see this many
#: (``sfm.database.global_options``; docs/logs/sfm/global-mapper-dev.txt).
TRACKS_PER_VIEW = 1000
#: where the incremental mapping (after its retries) registers fewer than this share of the images, map
#: once more with the global mapper and keep the model with more images, then points (``--retry-partial``;
#: docs/design.md "SfM defaults", "The global retry": validation sequence street-808 registers 13 of 40
#: with the incremental mapper, AUC@5 9.1, and all 40 with the global one, 70.4; every other mapping of
#: today's defaults on the validation and benchmark sequences registers all its images).
PARTIAL_SHARE = 0.9
#: the share of the tracks the incremental mapper maps on before every track is triangulated into its
#: poses (``--map-share``, ``sfm.database.run_mapping``'s ``map_share``); 1: every track. Round 20
#: (docs/design.md "SfM defaults") failed 0.33: the mapping 60 % faster, the looser triangulated model's
#: refinement slower by as much, pooled AUC@5 97.2 -> 96.5.
MAP_SHARE = 1.0
#: map with the cameras' prior intrinsics fixed, then free them (docs/design.md "SfM defaults", round 14).
MAP_PRIOR_INTRINSICS = False
#: a mapped model with fewer 3D points than this share of the merged keypoints has probably collapsed:
#: validation sequence street-788 maps 0.6 % (focal length 345 px against 604); the 14 other free
#: mappings of rounds 13 and 14, two development sequences and the collapse scan, 12.5-16.5 %
#: (docs/design.md "SfM defaults", round 14). Below it ``reconstruct`` maps once more on the prior
#: intrinsics (``--retry-collapsed``; docs/design.md "The collapse retry") and warns if the model it
#: keeps is still below it.
COLLAPSED_SHARE = 0.03


def register(subparsers: argparse._SubParsersAction) -> None:
    from ..sfm.refine import GAUGES, STRATEGIES
    from .match import add_matcher_arguments

    p = subparsers.add_parser(
        "reconstruct",
        help="structure from motion: match pairs, COLMAP database, incremental mapping",
        description="Match image pairs with AffineFormer and reconstruct the scene with COLMAP (pycolmap).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images", metavar="IMAGES_DIR", help="folder of images (searched recursively)")
    p.add_argument("output", metavar="OUTPUT_DIR", help="output folder (created if missing)")
    p.add_argument(
        "--pairs",
        default="exhaustive",
        help="exhaustive (default), sequential, sequential:N, or a text file of 'name0 name1' lines",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument(
        "--shard", metavar="I/N", help="only match every N-th pair starting at I (0-based); no mapping"
    )
    mode.add_argument(
        "--merge", action="store_true", help="only merge the cached matches of all shards and map"
    )
    p.add_argument(
        "--camera-mode",
        choices=("auto", "single", "per_image", "per_folder"),
        default="auto",
        help="how images share camera intrinsics (COLMAP's camera mode, default auto)",
    )
    p.add_argument(
        "--camera-params", type=camera_params, default=None, metavar="F,CX,CY[,K]",
        help="known intrinsics of every camera (COLMAP's SIMPLE_RADIAL: focal length, principal point in "
        "COLMAP's pixels, where the image corner is 0 and a centred point is W/2,H/2, radial term, default "
        "0), kept fixed by every bundle adjustment; default: estimated from COLMAP's prior or the EXIF",
    )
    p.add_argument(
        "--quantum",
        type=float,
        default=1.0,
        metavar="PX",
        help="keypoints of different pairs closer than this merge into one (default 1 px)",
    )
    p.add_argument(
        "--keypoint-stride", type=int, default=KEYPOINT_STRIDE, metavar="N",
        help="keep the matches on every N-th coarse cell of each pair's first image along both axes (about "
        f"1/N^2 of them, the same cells in every pair, so tracks stay whole; default {KEYPOINT_STRIDE})",
    )
    p.add_argument(
        "--min-matches", type=int, default=15, help="pairs with fewer matches are ignored (default 15)"
    )
    p.add_argument(
        "--max-error", type=float, default=MAX_ERROR, metavar="PX",
        help="COLMAP's pixel error bound for geometric verification, triangulation and the mapper's "
        f"outlier filter (absolute pose: 3x; default {MAX_ERROR:g}, chosen on validation sequences, "
        "docs/design.md 'SfM defaults'; COLMAP's own is 4)",
    )
    p.add_argument(
        "--init-angle", type=float, default=INIT_ANGLE, metavar="DEG",
        help="the incremental mapper's bound on the initial pair's median triangulation angle; where no "
        "pair meets it the mapper halves it twice, each failed search a pass over the pairs (COLMAP's "
        f"init_min_tri_angle; default {INIT_ANGLE:g}); smaller is faster on footage of small baselines",
    )
    p.add_argument(
        "--retry-init-angle", type=float, default=RETRY_INIT_ANGLE, metavar="DEG",
        help="if the mapping registers no image (low parallax: no initial pair reaches COLMAP's 16, 8 or 4 "
        "degrees of triangulation angle), map once more with the initial pair's bound started at DEG; the "
        f"mapper halves it twice (default {RETRY_INIT_ANGLE:g}: 4, 2, 1, off where --init-angle is at most "
        "that; 0: no retry)",
    )
    p.add_argument(
        "--retry-collapsed", type=float, default=COLLAPSED_SHARE, metavar="SHARE",
        help="if the mapped model has fewer 3D points than SHARE of the merged keypoints (a collapse: the "
        "focal length drifted while few views were registered), map once more with the prior intrinsics "
        "fixed, then freed, and keep the model with more images, then points (as --map-prior-intrinsics "
        f"does; default {COLLAPSED_SHARE:g}; 0: no retry)",
    )
    p.add_argument(
        "--retry-partial", type=float, default=PARTIAL_SHARE, metavar="SHARE",
        help="if the incremental mapping registers fewer than SHARE of the images, map once more with the "
        "global mapper (no initial pair needed) and keep the model with more images, then points (default "
        f"{PARTIAL_SHARE:g}; 0: no retry)",
    )
    add_matcher_arguments(
        p, MIN_CONFIDENCE, ", chosen on validation sequences, docs/design.md 'SfM defaults'; applied to the "
        "cached matches",
    )
    p.add_argument(
        "--jobs", type=int, default=0, metavar="N",
        help="match the pairs in N processes, each with its share of the torch threads (default 0: "
        f"{MATCH_JOBS} on a CPU with the torch backend when at least {MIN_PAIRS_PER_JOB} pairs per process "
        "are to be matched, else 1; the same matches as one process)",
    )
    p.add_argument(
        "--colmap-threads", type=int, default=-1, metavar="N",
        help="threads of COLMAP's geometric verification and mapping (default -1: all)",
    )
    p.add_argument(
        "--mapper", choices=("incremental", "global"), default=MAPPER,
        help="COLMAP's incremental mapper, or its global one (GLOMAP: rotation averaging, then all cameras "
        f"and points positioned at once, then bundle adjustment; default {MAPPER})",
    )
    p.add_argument(
        "--tracks-per-view", type=int, default=TRACKS_PER_VIEW, metavar="N",
        help="with --mapper global: position cameras and points on a subset of the tracks, enough for every "
        f"image to see N of them (GLOMAP's track_required_tracks_per_view; default {TRACKS_PER_VIEW}; 0: "
        "every track, slower); the re-triangulation afterwards restores the rest",
    )
    p.add_argument(
        "--map-share", type=float, default=MAP_SHARE, metavar="SHARE",
        help="the incremental mapper registers the images on a random SHARE of the tracks, then every track "
        "is triangulated into its poses and the model bundle-adjusted (faster mapping; default "
        f"{MAP_SHARE:g}: every track)",
    )
    p.add_argument(
        "--global-filter-error", type=float, default=0.0, metavar="PX",
        help="with --mapper global (and its retry): the global mapper's track filter drops observations "
        "farther than PX from their projection, measured at the cameras' prior focal length (default 0: "
        "--max-error)",
    )
    p.add_argument(
        "--global-ba-growth", type=float, default=GLOBAL_BA_GROWTH, metavar="F",
        help="the mapper bundle-adjusts the whole model whenever it has grown by this factor in images or 3D "
        f"points (COLMAP's ba_global_frames_ratio / ba_global_points_ratio; default {GLOBAL_BA_GROWTH:g}); "
        "larger is faster",
    )
    p.add_argument(
        "--global-ba-refinements", type=int, default=GLOBAL_BA_REFINEMENTS, metavar="N",
        help="the most rounds (adjust, re-triangulate, filter) of each of the mapper's global bundle "
        f"adjustments (COLMAP's ba_global_max_refinements, 5 there; default {GLOBAL_BA_REFINEMENTS}); "
        "fewer is faster",
    )
    p.add_argument(
        "--local-ba-refinements", type=int, default=LOCAL_BA_REFINEMENTS, metavar="N",
        help="the most rounds (adjust, merge and complete tracks, filter) of each of the mapper's local "
        f"bundle adjustments (COLMAP's ba_local_max_refinements; default {LOCAL_BA_REFINEMENTS}); fewer is "
        "faster",
    )
    p.add_argument(
        "--refine-tracks", type=int, default=None, metavar="ROUNDS",
        help="multi-view keypoint refinement of the model's tracks with the network's refiner, then bundle "
        f"adjustment, this many rounds (default {REFINE_TRACKS}, chosen on validation sequences, "
        "docs/design.md 'SfM defaults'; 0 with --backend onnxruntime; 0 = off; affineformer.sfm.refine)",
    )
    p.add_argument(
        "--coarse-tracks", action="store_true",
        help="map with every keypoint at its coarse cell centre (the same cells in every pair: long tracks) "
        "under a bound of half a cell's diagonal, then let the track refinement restore sub-pixel positions "
        "and keep what fits --max-error (Detector-Free SfM's coarse-to-fine scheme; needs --refine-tracks)",
    )
    p.add_argument(
        "--extend-tracks", action=argparse.BooleanOptionalAction, default=None,
        help="after each refinement round, add observations in covisible views a track never matched, "
        "where the refiner finds the reference's content within --max-error of the projection and back "
        "(affineformer.sfm.refine.extend_tracks; needs --refine-tracks; default: on when the tracks are "
        "refined, docs/design.md 'SfM defaults' round 7)",
    )
    p.add_argument(
        "--extend-views", type=int, default=None, metavar="N",
        help="with --extend-tracks: try at most N views per track, those farthest from its reference view "
        f"(0: every covisible view; default {EXTEND_VIEWS} with the extension, docs/design.md 'SfM defaults' "
        "rounds 9 and 23)",
    )
    p.add_argument(
        "--final-max-error", type=float, default=None, metavar="PX",
        help="after the track refinement (and extension), every 3D point loses its observations reprojected "
        f"farther than PX, then bundle adjustment once more (0: off; default {FINAL_MAX_ERROR:g} where the "
        "refinement runs and --max-error allows, docs/design.md 'SfM defaults' rounds 11 and 16; needs "
        "--refine-tracks)",
    )
    p.add_argument(
        "--map-prior-intrinsics", action=argparse.BooleanOptionalAction, default=MAP_PRIOR_INTRINSICS,
        help="incremental mapping with every camera's prior intrinsics fixed (EXIF focal length, else "
        "COLMAP's 1.2 x the larger image side), then one bundle adjustment with them free, before the track "
        "refinement "
        "(against a focal length that drifts while few views are registered; default "
        f"{'on' if MAP_PRIOR_INTRINSICS else 'off'}, docs/design.md 'SfM defaults' round 14; no effect with "
        "--camera-params)",
    )
    p.add_argument(
        "--final-passes", type=int, default=FINAL_PASSES, metavar="N",
        help="with --final-max-error: filter and bundle-adjust up to N times, stopping when a pass removes "
        f"nothing (default {FINAL_PASSES}, docs/design.md 'SfM defaults' rounds 13 and 16)",
    )
    p.add_argument(
        "--final-robust", type=robust_loss, default=None, metavar="KIND:SCALE",
        help="after the track refinement (and before --final-max-error), bundle-adjust the model once with "
        "a robust loss (cauchy, soft_l1 or huber) at SCALE px; 'off': none (default "
        f"{':'.join(map(str, FINAL_ROBUST)) or 'off'} where the refinement runs, docs/design.md 'SfM "
        "defaults' round 16; needs --refine-tracks)",
    )
    p.add_argument(
        "--ba-tolerance", type=float, default=BA_TOLERANCE, metavar="SHARE",
        help="every bundle adjustment (the mapper's, the track refinement's and extension's, the final "
        "stages') stops when an iteration lowers the cost by less than SHARE of it (Ceres' "
        "function_tolerance; default "
        f"{BA_TOLERANCE:g}; 0: COLMAP's, on to the gradient tolerance or 100 iterations); larger is faster",
    )
    p.add_argument(
        "--ba-strategy", choices=STRATEGIES, default=BA_STRATEGY,
        help="trust region of the bundle adjustments after the mapping (the track refinement's and "
        "extension's, the final stages'; the mapper's own stay COLMAP's): lm (Levenberg-Marquardt, "
        f"COLMAP's) or dogleg (default {BA_STRATEGY}, docs/design.md 'SfM defaults' rounds 21-23)",
    )
    p.add_argument(
        "--ba-gauge", choices=GAUGES, default=BA_GAUGE,
        help="what those bundle adjustments hold fixed: two-cameras (COLMAP's: the first camera and its "
        "distance to the second) or free (nothing; the model may move as a whole, which no pose error "
        f"sees); default {BA_GAUGE}, docs/design.md 'SfM defaults' rounds 21-23",
    )
    p.add_argument(
        "--refine-passes", type=int, default=None, metavar="N",
        help="passes of the refiner per observation in the track refinement and extension (0: the weights' "
        f"own number of refinement passes, as in matching; default {REFINE_PASSES} where the refinement "
        "runs, docs/design.md 'SfM defaults' round 23); fewer is faster",
    )
    p.add_argument(
        "--export-hloc", metavar="DIR", default=None,
        help="also write the merged keypoints and matches as hloc's features.h5 / matches.h5 into DIR",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar and no COLMAP log")
    p.set_defaults(func=run)


def robust_loss(text: str) -> tuple[str, float] | tuple[()]:
    """``--final-robust KIND:SCALE``: a loss of :data:`affineformer.sfm.refine.ROBUST_LOSSES` and its
    scale in pixels; ``off``: ``()``."""
    from ..sfm.refine import ROBUST_LOSSES

    if text == "off":
        return ()
    kind, _, scale = text.partition(":")
    try:
        value = float(scale)
    except ValueError:
        value = -1.0
    if kind not in ROBUST_LOSSES or not value > 0:
        raise argparse.ArgumentTypeError(
            f"expected off or KIND:SCALE with KIND one of {', '.join(ROBUST_LOSSES)} and a positive scale "
            f"in px, got {text!r}")
    return kind, value


def camera_params(text: str) -> tuple[float, float, float, float]:
    """``--camera-params`` "F,CX,CY[,K]" -> (f, cx, cy, k); argparse reports a bad value in one line."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (3, 4) or not all(map(math.isfinite, values)) or values[0] <= 0:
        raise argparse.ArgumentTypeError(f"expected F,CX,CY or F,CX,CY,K with F > 0, got {text!r}")
    return tuple(values + [0.0] * (4 - len(values)))


def settle_options(args: argparse.Namespace) -> None:
    """Fill in the defaults that depend on other options (the refinement and extension follow the
    backend and each other) and reject inconsistent or out-of-range values with a one-line error
    (:class:`~affineformer.errors.UserError`), in place. ``run`` calls it first; a script that runs a
    stage of its own (the refinement of a copied model) calls it on the same parsed options."""
    from ..errors import UserError

    if getattr(args, "min_verified", None) is None:
        # COLMAP verifies every pair itself (15 inliers); a pair-level overlap check tuned for two-view
        # use would drop weak but useful edges of the view graph
        args.min_verified = 0
    if args.refine_tracks is None:  # the refiner reads the torch network's fine features
        args.refine_tracks = REFINE_TRACKS if args.backend == "torch" else 0
    if args.refine_tracks < 0:
        raise UserError(f"--refine-tracks must be at least 0, got {args.refine_tracks}")
    if args.refine_tracks > 0 and args.backend != "torch":
        raise UserError("--refine-tracks reads the network's fine features: use --backend torch")
    if args.extend_tracks is None:  # the default follows the refinement it needs
        args.extend_tracks = EXTEND_TRACKS and args.refine_tracks > 0
    if args.extend_views is None:  # round 9's (23's) default applies where the extension it limits runs
        args.extend_views = EXTEND_VIEWS if args.extend_tracks else 0
    if args.extend_views < 0:
        raise UserError(f"--extend-views must be at least 0, got {args.extend_views}")
    if args.extend_views and not args.extend_tracks:
        raise UserError("--extend-views limits --extend-tracks: give both")
    if args.refine_passes is None:  # round 23's default applies where the refinement it sets runs
        args.refine_passes = REFINE_PASSES if args.refine_tracks > 0 else 0
    if args.refine_passes < 0:
        raise UserError(f"--refine-passes must be at least 0, got {args.refine_passes}")
    if args.refine_passes and args.refine_tracks < 1:
        raise UserError("--refine-passes sets the track refinement's passes: give --refine-tracks 1 or more")
    if args.extend_tracks and args.refine_tracks < 1:
        raise UserError("--extend-tracks needs the track refinement (--refine-tracks 1 or more)")
    refined = args.refine_tracks > 0  # round 16's defaults apply where the refinement they act on runs
    if args.final_max_error is None:
        args.final_max_error = FINAL_MAX_ERROR if refined and FINAL_MAX_ERROR <= args.max_error else 0.0
    if args.final_robust is None:
        args.final_robust = FINAL_ROBUST if refined else ()
    if not 0.0 <= args.final_max_error <= args.max_error:
        raise UserError(f"--final-max-error must be between 0 and --max-error ({args.max_error:g}), got "
                        f"{args.final_max_error:g}")
    if args.final_passes < 1:
        raise UserError(f"--final-passes must be 1 or more, got {args.final_passes}")
    if args.final_max_error and args.refine_tracks < 1:
        raise UserError("--final-max-error filters the refined tracks: give --refine-tracks 1 or more")
    if args.final_robust and args.refine_tracks < 1:
        raise UserError("--final-robust adjusts the refined tracks: give --refine-tracks 1 or more")
    if args.coarse_tracks and args.refine_tracks < 1:
        raise UserError("--coarse-tracks needs the track refinement (--refine-tracks 1 or more)")
    if args.quantum <= 0:
        raise UserError(f"--quantum must be positive, got {args.quantum}")
    if args.max_error <= 0:
        raise UserError(f"--max-error must be positive, got {args.max_error}")
    if args.keypoint_stride < 1:
        raise UserError(f"--keypoint-stride must be at least 1, got {args.keypoint_stride}")
    if args.min_matches < 1:
        raise UserError(f"--min-matches must be at least 1, got {args.min_matches}")
    if not 0.0 <= args.retry_partial <= 1.0:
        raise UserError(f"--retry-partial must be a share in [0, 1], got {args.retry_partial:g}")
    if not 0.0 <= args.retry_collapsed <= 1.0:
        raise UserError(f"--retry-collapsed must be a share in [0, 1], got {args.retry_collapsed:g}")
    if not 0.0 < args.init_angle < 90.0:
        raise UserError(f"--init-angle must be between 0 and 90 degrees, got {args.init_angle:g}")
    if args.retry_init_angle >= args.init_angle and args.retry_init_angle == RETRY_INIT_ANGLE:
        args.retry_init_angle = 0.0  # the default retry from where the first mapping starts would repeat it
    if not 0.0 <= args.retry_init_angle < args.init_angle:
        raise UserError(
            f"--retry-init-angle must be at least 0 and below --init-angle's {args.init_angle:g} "
            f"degrees, got {args.retry_init_angle:g}"
        )
    if not args.ba_tolerance >= 0.0:
        raise UserError(f"--ba-tolerance must be at least 0, got {args.ba_tolerance:g}")
    if args.global_ba_refinements < 1:
        raise UserError(f"--global-ba-refinements must be at least 1, got {args.global_ba_refinements}")
    if args.local_ba_refinements < 1:
        raise UserError(f"--local-ba-refinements must be at least 1, got {args.local_ba_refinements}")
    if args.global_filter_error < 0:
        raise UserError(f"--global-filter-error must be at least 0, got {args.global_filter_error:g}")
    if not 0.0 < args.map_share <= 1.0:
        raise UserError(f"--map-share must be a share in (0, 1], got {args.map_share:g}")
    if args.map_share < 1.0 and args.mapper == "global":  # it would be ignored: say so instead
        raise UserError("--map-share applies to the incremental mapper; the global one has --tracks-per-view")
    if args.tracks_per_view < 0:
        raise UserError(f"--tracks-per-view must be at least 0, got {args.tracks_per_view}")
    if args.jobs < 0:
        raise UserError(f"--jobs must be at least 0 (0: automatic), got {args.jobs}")
    if not args.global_ba_growth > 1.0:
        raise UserError(f"--global-ba-growth must be above 1, got {args.global_ba_growth}")


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from ..errors import UserError
    from ..sfm import list_images, make_pairs, parse_shard, shard_pairs
    from ..sfm.pipeline import StageClock, match_pairs, reconstruct_from_cache

    settle_options(args)
    images, output = Path(args.images), Path(args.output)
    names = list_images(images)
    pairs = make_pairs(names, args.pairs)
    if output.exists() and not output.is_dir():
        raise UserError(f"output is a file, expected a folder: {output}")
    if not output.parent.is_dir():
        raise UserError(f"parent of the output folder does not exist: {output.parent}")
    if args.export_hloc is not None and not Path(args.export_hloc).parent.is_dir():
        raise UserError(f"parent of the hloc export folder does not exist: {Path(args.export_hloc).parent}")
    output.mkdir(exist_ok=True)
    settings = matcher_settings(args)
    cache = output / "matches"
    timings: dict[str, float] = {}

    if not args.merge:
        todo = shard_pairs(pairs, *parse_shard(args.shard)) if args.shard else pairs
        match_fn = PairMatcher(args, images)
        clock = StageClock(timings)
        jobs, threads, per_job = matching_jobs(args)
        new, cached = match_pairs(todo, match_fn, cache, settings, progress=not args.quiet, jobs=jobs,
                                  threads=threads, min_per_job=per_job)
        clock.lap("matching")
        where = f"shard {args.shard}: " if args.shard else ""
        m = match_fn.matcher  # None when every pair came from the cache or the workers matched them
        how = "" if m is None else f" on {m.device.type} ({m.precision})"
        if m is None and new:  # matched here by worker processes
            match_fn.warn = False  # the first worker printed the file's caveat
            how = (f" on {matcher_device(args)} ({json.loads(settings)['precision']}) in {jobs} processes of "
                   f"{threads} thread{'s' if threads > 1 else ''}")
        counts = f"{new} pair(s), {cached} already cached ({len(todo)} of {len(pairs)} pairs)"
        rate = f", {new / timings['matching']:.2f} pairs/s" if new else ""
        print(f"{where}matched {counts}{how} in {timings['matching']:.1f} s{rate}")
        if args.shard:
            print("when all shards are done, run the same command with --merge instead of --shard")
            return 0

    lattices, map_error = None, args.max_error
    if args.coarse_tracks or args.keypoint_stride > 1:
        lattices, cell_error = coarse_lattices(args, images, names)
    if args.coarse_tracks:
        map_error = cell_error
        print(f"coarse tracks: mapping at {map_error:.2f} px, then refinement to {args.max_error:g} px")
    with colmap_log(verbose=not args.quiet):
        merged, verified, summary = reconstruct_from_cache(
            pairs,
            images,
            output,
            settings,
            camera_mode=args.camera_mode,
            quantum=args.quantum,
            min_matches=args.min_matches,
            max_error=map_error,
            num_threads=args.colmap_threads,
            timings=timings,
            min_confidence=getattr(args, "min_confidence", 0.0),
            keypoint_stride=args.keypoint_stride,
            lattices=lattices,
            coarse_tracks=args.coarse_tracks,
            global_ba_growth=args.global_ba_growth,
            retry_init_angle=args.retry_init_angle or None,
            camera_params=getattr(args, "camera_params", None),
            prior_intrinsics=args.map_prior_intrinsics,
            collapse_share=args.retry_collapsed or None,
            global_ba_refinements=args.global_ba_refinements,
            ba_tolerance=args.ba_tolerance,
            mapper=args.mapper,
            tracks_per_view=args.tracks_per_view or None,
            partial_share=args.retry_partial or None,
            global_filter_error=args.global_filter_error or None,
            map_share=args.map_share,
            ba_strategy=args.ba_strategy,
            ba_gauge=args.ba_gauge,
            init_angle=args.init_angle,
            local_ba_refinements=args.local_ba_refinements,
        )
    if args.export_hloc is not None:
        from ..sfm.hloc_io import write_hloc

        Path(args.export_hloc).mkdir(exist_ok=True)
        for path in write_hloc(merged, args.export_hloc):
            print(f"wrote {path}")
    n_kp = sum(len(k) for k in merged.keypoints.values())
    print(
        f"{len(merged.keypoints)} images, {n_kp} merged keypoints, {len(merged.matches)} matched pairs, "
        f"{verified} verified"
    )
    if summary.num_registered == 0:
        write_timings(output, timings)
        angle = args.retry_init_angle if args.mapper == "incremental" else 0  # the global one has no retry
        also = [f"from a {angle:g} degree initial angle"] if angle else []
        if summary.partial_registered is not None:
            also.append("with the global mapper")
        which = "" if args.mapper == "incremental" else " with the global mapper"
        retried = f" (also {' and '.join(also)})" if also else ""
        print(f"reconstruction failed: COLMAP could not register any image pair{which}{retried}",
              file=sys.stderr)
        return 1
    if "mapping_retry" in timings:
        print(
            f"the first mapping registered nothing (low parallax?); mapped again with the initial pair's "
            f"triangulation angle from {summary.init_min_tri_angle:g} degrees (--retry-init-angle)"
        )
    if summary.collapsed_points3D is not None:
        kept = ("kept the new model" if summary.prior_intrinsics else
                "the first model had as many images and points; kept it")
        print(f"the first mapped model looked collapsed ({summary.collapsed_points3D} 3D points, "
              f"{100.0 * summary.collapsed_points3D / n_kp:.1f} % of the merged keypoints, below "
              f"--retry-collapsed's {100 * args.retry_collapsed:g} %); mapped again on the prior "
              f"intrinsics: {kept}")
    if summary.partial_registered is not None:
        kept = ("kept the global mapper's model" if summary.mapper == "global" else
                "the global mapper registered no more; kept the first model")
        print(f"the incremental mapping registered {summary.partial_registered} of {summary.num_images} "
              f"images, below --retry-partial's {100 * args.retry_partial:g} %; mapped again with the global "
              f"mapper: {kept}")
    print(f"{summary}; model in {summary.path}")
    given = (args.map_prior_intrinsics or summary.collapsed_points3D is not None
             or getattr(args, "camera_params", None) is not None)
    note = collapse_note(summary.num_points3D, n_kp, given)
    if note:
        print(note, file=sys.stderr)
    if args.refine_tracks > 0:
        clock = StageClock(timings)
        with colmap_log(verbose=not args.quiet):
            refine_model(args, images, summary.path, match_fn if not args.merge else None, map_error)
        clock.lap("refinement")
    write_timings(output, timings)
    print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()))
    return 0


def collapse_note(points3D: int, keypoints: int, intrinsics_given: bool) -> str | None:
    """The warning ``reconstruct`` prints when the mapped model has fewer than :data:`COLLAPSED_SHARE`
    3D points per merged keypoint (None otherwise), with what to try unless the run already did."""
    from ..sfm.pipeline import collapsed

    if not collapsed(points3D, keypoints, COLLAPSED_SHARE):
        return None
    hint = "" if intrinsics_given else (
        "; the focal length may have drifted in the mapping: try --map-prior-intrinsics, or give the "
        "camera with --camera-params")
    return (f"warning: only {points3D} 3D points for {keypoints} merged keypoints "
            f"({100.0 * points3D / keypoints:.1f} %): the model has probably collapsed{hint}")


def write_timings(output, timings: dict[str, float]) -> None:
    """``OUTPUT_DIR/timings.json``: the seconds of each stage of this run (matching, merge, database,
    verification, mapping, refinement; a stage that did not run is absent)."""
    import json

    from ..io import atomic_output

    with atomic_output(output / "timings.json") as tmp:
        tmp.write_text(json.dumps({k: round(v, 3) for k, v in timings.items()}, indent=1))


def coarse_lattices(args: argparse.Namespace, images, names) -> tuple[dict, float]:
    """Each image's coarse cell centres at the size the matcher gives it (``--max-size``), and the
    mapping bound of ``--coarse-tracks``: half the largest cell diagonal in original pixels (the
    farthest a keypoint moves to its cell centre), or ``--max-error`` if that is larger."""
    import numpy as np

    from ..inference.matcher import network_max_size
    from ..io import network_size, read_image_file
    from ..sfm.merge import coarse_lattice

    max_size = network_max_size(args.max_size)
    lattices, bound = {}, float(args.max_error)
    for name in names:
        h, w = read_image_file(images / name).shape[:2]
        nw, nh = network_size(w, h, max_size)
        lattices[name] = coarse_lattice((w / nw, h / nh))
        bound = max(bound, float(np.hypot(*lattices[name][1])) / 2.0)
    return lattices, bound


def adjustment_solver(args: argparse.Namespace) -> dict:
    """How the bundle adjustments after the mapping solve (``--ba-tolerance``, ``--ba-strategy``,
    ``--ba-gauge``), as the keyword arguments of ``sfm.refine``'s adjusting functions."""
    return {"tolerance": args.ba_tolerance, "strategy": args.ba_strategy, "gauge": args.ba_gauge}


def final_stages(args: argparse.Namespace, rec, report: bool = False, fixed: bool = False) -> str:
    """The stages of ``reconstruct`` after the track refinement, on ``rec`` (pycolmap Reconstruction, in
    place): ``--final-robust``'s adjustment, then ``--final-max-error``'s filter and adjustments
    (docs/design.md "SfM defaults", rounds 13 and 16). ``report``: the solvers' reports; ``fixed``: the
    intrinsics stay. Returns what they did for the summary line ("" when both are off)."""
    from ..sfm.refine import filter_and_adjust, robust_adjust

    done, solver = "", adjustment_solver(args)
    if args.final_robust:
        loss, scale = args.final_robust
        robust_adjust(rec, loss, scale, report, fixed, **solver)
        done = (f"; one {loss} adjustment at {scale:g} px, mean reprojection error "
                f"{rec.compute_mean_reprojection_error():.3f} px")
    if args.final_max_error:
        removed = filter_and_adjust(rec, args.final_max_error, report, fixed, args.final_passes, **solver)
        done += (f"; {removed} observations off by more than {args.final_max_error:g} px removed "
                 f"({args.final_passes} pass{'es' if args.final_passes > 1 else ''} at most), mean "
                 f"reprojection error {rec.compute_mean_reprojection_error():.3f} px")
    return done


def refine_model(args: argparse.Namespace, images, model_path, match_fn=None, map_error=None) -> None:
    """Refine the tracks of the COLMAP model at ``model_path`` in place (:mod:`affineformer.sfm.refine`),
    written atomically, and print what changed. ``map_error``: the bound the model was mapped with;
    when it is looser than ``--max-error`` (``--coarse-tracks``), the refiner may move observations
    that far (plus ``--max-error``) and what then misses ``--max-error`` is filtered out."""
    import shutil

    from ..io import unique_temp_path
    from ..sfm.database import import_pycolmap
    from ..sfm.refine import MAX_SHIFT_PX, refine_reconstruction
    from .match import build_matcher

    pycolmap = import_pycolmap()
    report = pycolmap.logging.minloglevel <= 0  # read once: pycolmap calls may reset the level
    matcher = getattr(match_fn, "matcher", None) or build_matcher(args, warn=getattr(match_fn, "warn", True))
    rec = pycolmap.Reconstruction(str(model_path))
    loose = map_error is not None and map_error > args.max_error
    fixed = getattr(args, "camera_params", None) is not None  # known cameras stay as given
    stats = refine_reconstruction(
        rec, matcher, images, rounds=args.refine_tracks,
        max_shift=max(MAX_SHIFT_PX, map_error + args.max_error) if loose else MAX_SHIFT_PX,
        max_error=args.max_error if loose or args.extend_tracks else None, extend=args.extend_tracks,
        extend_views=args.extend_views or None, passes=args.refine_passes or None, fixed_intrinsics=fixed,
        **adjustment_solver(args),
    )
    final = final_stages(args, rec, report, fixed)
    tmp = unique_temp_path(model_path)
    tmp.mkdir()
    try:
        rec.write(str(tmp))
        old = unique_temp_path(model_path)
        model_path.rename(old)
        tmp.rename(model_path)
        shutil.rmtree(old)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(
        f"refined {stats.moved} of {stats.observations} observations of {stats.tracks} tracks (median shift "
        f"{stats.median_shift_px:.2f} px); mean reprojection error {stats.reprojection_before:.3f} -> "
        f"{stats.reprojection_after:.3f} px"
        + (f"; {stats.added} observations added by track extension" if args.extend_tracks else "")
        + final
    )


#: The options (argparse destinations) whose values key the match cache (:func:`matcher_settings`);
#: every other option of ``reconstruct`` acts after matching, so changing it reuses the cached matches
#: (scripts/validate_sfm_defaults.py derives its ``AFTER_MATCHING`` from this).
MATCHING_OPTIONS = ("variant", "weights", "max_size", "threshold", "prewarp", "min_verified", "rotation",
                    "scale", "backend", "precision")
#: the values of those that a namespace built without the matcher's full option set may lack
MATCHING_DEFAULTS = {"min_verified": None, "rotation": "none", "scale": "none", "backend": "torch"}


def matcher_settings(args: argparse.Namespace) -> str:
    """The options that change the matches (the cache key); the device is deliberately not one, the
    precision it resolves to is. ``--min-confidence`` is not one either: the cache keeps every match
    with its calibrated confidence and the floor applies when the cache is read, so changing it never
    matches again."""
    import json
    import os
    import warnings

    from ..runtime import resolve_device, resolve_precision
    from ..weights import choose_variant, resolve_weights

    variant = choose_variant(args.variant, args.weights)  # None (left out): the file's own, as main does
    weights = args.weights
    # a file (the shipped one for "default") is keyed by path, size and time, so new weights or new
    # inference defaults in its metadata (docs/design.md) never reuse stale matches
    if weights.lower() != "none":
        with warnings.catch_warnings():  # the Matcher itself warns when no file is shipped
            warnings.simplefilter("ignore")
            path = resolve_weights(variant, "default" if weights.lower() == "default" else weights)
        try:
            st = os.stat(path)
            weights = f"{weights}:{os.path.abspath(path)}:{st.st_size}:{int(st.st_mtime)}"
        except (OSError, TypeError):
            pass  # the Matcher reports the missing file (TypeError: none shipped, path is None)
    values = {dest: getattr(args, dest, MATCHING_DEFAULTS.get(dest)) for dest in MATCHING_OPTIONS}
    precision = resolve_precision(args.precision, resolve_device(args.device))
    values |= {"variant": variant, "weights": weights, "precision": precision}
    return json.dumps(values, sort_keys=True)


def matcher_device(args: argparse.Namespace) -> str:
    """The device type ``--device`` resolves to ("cpu", "cuda", ...)."""
    from ..runtime import resolve_device

    return resolve_device(args.device).type


def matching_jobs(args: argparse.Namespace) -> tuple[int, int, int]:
    """``(processes, torch threads each, the fewest pairs per process worth the processes)`` for
    :func:`~affineformer.sfm.pipeline.match_pairs`: ``--jobs`` where given (from one pair per process),
    else :data:`MATCH_JOBS` on a CPU with the torch backend from :data:`MIN_PAIRS_PER_JOB` uncached pairs
    per process, else one process with this process's threads."""
    import torch

    jobs, per_job = args.jobs, 1
    if jobs == 0:
        jobs = 1
        if args.backend == "torch" and matcher_device(args) == "cpu" and torch.get_num_threads() > 1:
            jobs, per_job = MATCH_JOBS, MIN_PAIRS_PER_JOB
    return jobs, max(1, torch.get_num_threads() // jobs), per_job


class PairMatcher:
    """``(name0, name1) -> (keypoints0, keypoints1, confidence)``; builds the model on first use and keeps
    the most recently used images loaded. ``warn``: print the weights file's caveat when the model is
    built (the matching workers after the first, and the refinement after workers matched, set it
    False: one note per command)."""

    def __init__(self, args: argparse.Namespace, image_dir, keep: int = 16) -> None:
        self.args, self.image_dir, self.keep = args, image_dir, keep
        self.warn = True
        self.matcher = None
        self.images: dict = {}

    def _image(self, name: str):
        if name not in self.images:
            if len(self.images) >= self.keep:
                self.images.pop(next(iter(self.images)))
            self.images[name] = self.matcher.load(self.image_dir / name, name)
        return self.images[name]

    def __call__(self, name0: str, name1: str):
        if self.matcher is None:
            from .match import build_matcher

            # every match is cached; --min-confidence applies when the cache is read
            self.matcher = build_matcher(argparse.Namespace(**{**vars(self.args), "min_confidence": 0.0}),
                                         warn=self.warn)
            self.matcher.feature_cache = self.keep  # an image's backbone runs once for its pairs
        result = self.matcher.match(self._image(name0), self._image(name1))
        return result.keypoints0, result.keypoints1, result.confidence


def colmap_log(verbose: bool):
    """Context manager: COLMAP's log at INFO when ``verbose``, else errors only; restored afterwards."""
    import contextlib

    from ..sfm.database import import_pycolmap

    @contextlib.contextmanager
    def manager():
        pycolmap = import_pycolmap()
        before = pycolmap.logging.minloglevel
        pycolmap.logging.minloglevel = 0 if verbose else 2
        try:
            yield
        finally:
            pycolmap.logging.minloglevel = before

    return manager()
