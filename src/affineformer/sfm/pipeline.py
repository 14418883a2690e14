"""Resumable pair matching with a per-pair cache, then merge -> database -> verification -> mapping.

Layout of the output folder::

    OUTPUT_DIR/
      matches/<key>.npz   one file per pair (keypoints0, keypoints1, confidence, names, settings)
      pairs.txt           the pairs of the last full run, one "name0 name1" per line
      database.db         COLMAP database (cameras, images, keypoints, matches, verified geometry)
      sparse/0, 1, ...    COLMAP models, the largest first

A cache file's key hashes the two image names and the matcher settings, so changing the model,
weights, size or threshold never reuses stale matches. Files appear atomically: an interrupted run
leaves only complete cache files and resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import UserError
from ..io import atomic_output
from .merge import MergedMatches, PairMatches, merge_matches, snap_pairs, stride_subsample

if TYPE_CHECKING:
    from .database import ReconstructionSummary

logger = logging.getLogger(__name__)

Pair = tuple[str, str]
#: ``match_fn(name0, name1) -> (keypoints0, keypoints1, confidence)`` in original-image pixels.
MatchFn = Callable[[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]]


def cache_path(cache_dir: Path, pair: Pair, settings: str) -> Path:
    """Cache file of ``pair`` under the matcher ``settings`` (a JSON string)."""
    digest = hashlib.sha1(json.dumps([pair[0], pair[1], settings]).encode()).hexdigest()[:20]
    return cache_dir / f"{digest}.npz"


def save_pair(
    path: Path, pair: Pair, settings: str, kp0: np.ndarray, kp1: np.ndarray, conf: np.ndarray
) -> None:
    """Write one pair's matches atomically."""
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        np.savez(
            f,
            name0=np.array(pair[0]),
            name1=np.array(pair[1]),
            settings=np.array(settings),
            keypoints0=np.asarray(kp0, np.float32).reshape(-1, 2),
            keypoints1=np.asarray(kp1, np.float32).reshape(-1, 2),
            confidence=np.asarray(conf, np.float32).reshape(-1),
        )


def load_pair(path: Path, pair: Pair, settings: str) -> PairMatches | None:
    """Read a cache file; ``None`` if it is absent, unreadable or belongs to another pair/settings."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if (str(z["name0"]), str(z["name1"]), str(z["settings"])) != (pair[0], pair[1], settings):
                return None
            return PairMatches(pair[0], pair[1], z["keypoints0"], z["keypoints1"], z["confidence"])
    except (OSError, ValueError, KeyError) as exc:
        logger.warning("ignoring unreadable cache file %s (%s)", path, exc)
        return None


def match_pairs(
    pairs: Sequence[Pair],
    match_fn: MatchFn,
    cache_dir: str | Path,
    settings: str,
    progress: bool = True,
    jobs: int = 1,
    threads: int | None = None,
    min_per_job: int = 1,
) -> tuple[int, int]:
    """Match every pair not yet cached; returns ``(newly matched, already cached)``.

    ``jobs`` > 1 (and at least ``min_per_job`` pairs per process to match, else one process): that many
    worker processes, each matching a contiguous run of the pairs with ``threads`` torch threads
    (default: this process's threads over ``jobs``, at least 1) and writing its cache files itself
    (:func:`match_in_processes`).
    ``match_fn`` must then be picklable (a module-level function or an object such as
    ``reconstruct``'s ``PairMatcher``); a pair's matches do not depend on which process computed them.
    """
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    todo = [p for p in pairs if load_pair(cache_path(cache_dir, p, settings), p, settings) is None]
    if jobs > 1 and len(todo) >= jobs * max(1, min_per_job):
        match_in_processes(todo, match_fn, cache_dir, settings, jobs, threads, progress)
        return len(todo), len(pairs) - len(todo)
    from tqdm import tqdm

    for pair in tqdm(todo, desc="matching", unit="pair", disable=not progress or not todo):
        kp0, kp1, conf = match_fn(*pair)
        save_pair(cache_path(cache_dir, pair, settings), pair, settings, kp0, kp1, conf)
    return len(todo), len(pairs) - len(todo)


def contiguous_chunks(items: Sequence, n: int) -> list[list]:
    """``items`` cut into ``n`` runs of consecutive items whose lengths differ by at most one (the
    longer ones first); with ``sequential`` pairs a run shares most of its images, whose backbone
    features a worker then computes once."""
    size, extra = divmod(len(items), n)
    out, start = [], 0
    for k in range(n):
        stop = start + size + (1 if k < extra else 0)
        out.append(list(items[start:stop]))
        start = stop
    return out


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into :class:`SystemExit` in this process, so that ``finally`` blocks run when the
    parent stops it: a worker stopped while it writes a cache file removes its temporary file
    (:func:`affineformer.io.atomic_output`) instead of leaving it in the cache folder."""
    import signal

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)


def _match_worker(match_fn: MatchFn, pairs: list[Pair], cache_dir: Path, settings: str, threads: int,
                  queue, first: bool = True) -> None:
    """One worker of :func:`match_in_processes`: match and cache ``pairs``, reporting each pair done
    (``("done", None)``), a failure (``("error", one line)``), and its end (``("exit", None)``).
    A worker other than the ``first`` turns off the notes of a ``match_fn`` that has a ``warn``
    attribute (``reconstruct``'s ``PairMatcher``), so that a weights file's caveat prints once."""
    _exit_on_sigterm()
    if not first and hasattr(match_fn, "warn"):
        match_fn.warn = False
    import torch

    torch.set_num_threads(threads)
    try:
        for pair in pairs:
            kp0, kp1, conf = match_fn(*pair)
            save_pair(cache_path(cache_dir, pair, settings), pair, settings, kp0, kp1, conf)
            queue.put(("done", None))
    except UserError as exc:
        queue.put(("error", str(exc)))
    except Exception as exc:  # the parent reports it as one line and stops
        queue.put(("error", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))
    finally:
        queue.put(("exit", None))


def match_in_processes(
    todo: Sequence[Pair], match_fn: MatchFn, cache_dir: Path, settings: str, jobs: int,
    threads: int | None = None, progress: bool = True,
) -> None:
    """Match ``todo`` in ``jobs`` spawned processes (:func:`contiguous_chunks` of it, ``threads`` torch
    threads each) with one progress bar here. On two CPU cores two processes of one thread match
    x1.12 the pairs per second of one process of two, their start included
    (``benchmarks/match_processes.py``, docs/design.md "Matching in processes"), with the same matches
    to the bit: a pair's computation does not depend on the thread count. A worker's failure (an
    exception, or a process that dies) stops the others and raises :class:`UserError` with its reason;
    the pairs cached until then stay cached (each file is written atomically), so a rerun resumes."""
    import multiprocessing as mp
    import queue as queues

    import torch
    from tqdm import tqdm

    threads = max(1, torch.get_num_threads() // jobs) if threads is None else int(threads)
    ctx = mp.get_context("spawn")  # no fork of a process whose torch thread pools already run
    messages = ctx.Queue()
    procs = [ctx.Process(target=_match_worker, args=(match_fn, chunk, cache_dir, settings, threads, messages,
                                                     k == 0), daemon=True)
             for k, chunk in enumerate(contiguous_chunks(todo, jobs))]
    error, running = None, len(procs)
    with tqdm(total=len(todo), desc=f"matching ({jobs} processes)", unit="pair", disable=not progress) as bar:
        try:
            for proc in procs:
                proc.start()
            while running and error is None:
                try:
                    kind, text = messages.get(timeout=1.0)
                except queues.Empty:
                    dead = [p for p in procs if p.exitcode not in (None, 0)]
                    if dead and messages.empty():
                        error = f"a matching process ended with exit code {dead[0].exitcode}"
                    continue
                if kind == "done":
                    bar.update(1)
                elif kind == "error":
                    error = text
                else:
                    running -= 1
        finally:  # after a failure, or an interruption here (running > 0), the others stop too
            for proc in procs:
                if (error is not None or running) and proc.is_alive():
                    proc.terminate()
                proc.join()
            messages.close()
    if error is not None:
        raise UserError(f"matching failed: {error}")


def load_all(pairs: Iterable[Pair], cache_dir: str | Path, settings: str) -> list[PairMatches]:
    """Load every pair's cache; UserError naming how many are missing."""
    cache_dir = Path(cache_dir)
    loaded: list[PairMatches] = []
    missing: list[Pair] = []
    for p in pairs:
        pm = load_pair(cache_path(cache_dir, p, settings), p, settings)
        if pm is None:
            missing.append(p)
        else:
            loaded.append(pm)
    if missing:
        raise UserError(
            f"{len(missing)} pair(s) not matched yet (e.g. {missing[0][0]} {missing[0][1]}); run the missing "
            "shards or run without --merge, with the same matcher options"
        )
    return loaded


def write_pairs_file(path: Path, pairs: Sequence[Pair]) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def reconstruct_from_cache(
    pairs: Sequence[Pair],
    image_dir: str | Path,
    output_dir: str | Path,
    settings: str,
    camera_mode: str = "auto",
    quantum: float = 1.0,
    min_matches: int = 15,
    num_threads: int = -1,
    timings: dict | None = None,
    min_confidence: float = 0.0,
    max_error: float = 4.0,
    keypoint_stride: int = 1,
    lattices: dict | None = None,
    coarse_tracks: bool = False,
    global_ba_growth: float | None = None,
    retry_init_angle: float | None = None,
    camera_params: tuple[float, ...] | None = None,
    prior_intrinsics: bool = False,
    collapse_share: float | None = None,
    global_ba_refinements: int | None = None,
    ba_tolerance: float = 0.0,
    mapper: str = "incremental",
    tracks_per_view: int | None = None,
    partial_share: float | None = None,
    global_filter_error: float | None = None,
    map_share: float | None = None,
    ba_strategy: str = "lm",
    ba_gauge: str = "two-cameras",
    init_angle: float | None = None,
    local_ba_refinements: int | None = None,
) -> tuple[MergedMatches, int, ReconstructionSummary]:
    """Merge the cached pairs with at least ``min_matches`` matches of confidence ``min_confidence``
    or more, write and verify the database, map.

    ``lattices``: name -> :func:`~affineformer.sfm.merge.coarse_lattice`, each image's coarse cell
    centres (needed by the next two). ``keypoint_stride``: keep only the matches on every N-th node of
    each first image's lattice (:func:`~affineformer.sfm.merge.stride_subsample`; 1 keeps all).
    ``coarse_tracks``: every keypoint is moved to its cell centre first
    (:func:`~affineformer.sfm.merge.snap_pairs`, the coarse tracks of Detector-Free SfM).
    ``num_threads``: threads of COLMAP's verification and mapping (-1: all). ``max_error``: COLMAP's
    pixel error bound in both (:func:`~affineformer.sfm.database.mapping_options`). ``global_ba_growth``:
    the mapper's growth factor between global bundle adjustments (None: COLMAP's). ``retry_init_angle``:
    if the mapping registers nothing, map once more with the initial pair's triangulation-angle bound
    started at this many degrees instead of ``init_angle`` (the mapper halves it twice; for footage of
    low parallax, where no pair reaches COLMAP's last 4 degrees; None, or not below ``init_angle``:
    no retry). ``timings``: if
    given, receives the seconds of each stage (``merge``, ``database``, ``verification``, ``mapping``,
    ``mapping_retry`` when it ran). ``camera_params``: known SIMPLE_RADIAL ``(f, cx, cy, k)`` of every
    camera, kept fixed in the mapping (:func:`~affineformer.sfm.database.write_database`).
    ``prior_intrinsics``: map with the cameras' prior intrinsics fixed, then free them in one bundle
    adjustment (:func:`~affineformer.sfm.database.run_mapping`'s ``release_intrinsics``).
    ``collapse_share``: if the mapped model (free intrinsics) has fewer 3D points than this share of
    the merged keypoints, map once more on the prior intrinsics (as ``prior_intrinsics`` does) and
    keep the model with more registered images, then more 3D points (:func:`collapsed`; None: no
    retry; timing ``mapping_prior_retry``; the summary's ``collapsed_points3D`` says it ran).
    ``global_ba_refinements``: the most rounds of each of the mapper's global bundle adjustments (None:
    COLMAP's; :func:`~affineformer.sfm.database.mapping_options`). ``ba_tolerance``: the mapper's bundle
    adjustments' (:func:`~affineformer.sfm.database.mapping_options`; 0: COLMAP's). ``mapper``:
    ``"incremental"`` or ``"global"`` (:func:`~affineformer.sfm.database.run_mapping`; the global one has
    no initial pair, so ``retry_init_angle`` does not apply to it); ``tracks_per_view``: the global
    mapper's (:func:`~affineformer.sfm.database.global_options`), and ``global_filter_error`` its track
    filter's bound (None: ``max_error``). ``partial_share``: if the incremental
    mapping (after its retries) registers fewer than this share of the images, map once more with the
    global mapper (which needs no initial pair) and keep the model with more registered images, then
    more 3D points (:func:`partially_registered`; None: no retry; timing ``mapping_global_retry``; the
    summary's ``partial_registered`` says it ran). ``map_share``: every incremental mapping here maps a
    random share of the tracks and then triangulates all of them into its poses
    (:func:`~affineformer.sfm.database.run_mapping`; None: every track). ``ba_strategy``, ``ba_gauge``:
    those of the bundle adjustment that frees the prior intrinsics (``prior_intrinsics``, the collapse
    retry; :func:`~affineformer.sfm.refine.bundle_adjust`). ``init_angle``: the first incremental
    mapping's bound on the initial pair's triangulation angle (None: COLMAP's 16 degrees; the mapper
    halves it twice where no pair meets it, each failed search costing a pass over the pairs).
    ``local_ba_refinements``: the most rounds of the mapper's local bundle adjustments (None: COLMAP's
    2; :func:`~affineformer.sfm.database.mapping_options`).

    Returns:
        (MergedMatches, number of verified pairs, ReconstructionSummary).
    """
    from .database import (  # imports pycolmap
        COLMAP_GLOBAL_BA_GROWTH,
        COLMAP_GLOBAL_BA_REFINEMENTS,
        COLMAP_INIT_MIN_TRI_ANGLE,
        COLMAP_LOCAL_BA_REFINEMENTS,
        run_mapping,
        verify_matches,
        write_database,
    )

    output_dir = Path(output_dir)
    clock = StageClock(timings)
    cached = [confident(pm, min_confidence) for pm in load_all(pairs, output_dir / "matches", settings)]
    if (keypoint_stride > 1 or coarse_tracks) and lattices is None:
        raise ValueError("keypoint_stride > 1 and coarse_tracks need the images' lattices")
    cached = stride_subsample(cached, keypoint_stride, lattices or {})
    if coarse_tracks:
        cached = snap_pairs(cached, lattices)
    loaded = [pm for pm in cached if len(pm.confidence) >= min_matches]
    merged = merge_matches(loaded, quantum=quantum)
    keep = {k: v for k, v in merged.matches.items() if len(v) >= min_matches}  # after one-to-one
    used = {n for pair in keep for n in pair}
    merged = MergedMatches(
        keypoints={n: kp for n, kp in merged.keypoints.items() if n in used},
        matches=keep,
        scores={k: merged.scores[k] for k in keep},
    )
    if len(used) < 2:
        raise UserError(f"no image pair has {min_matches} or more matches; nothing to reconstruct")
    clock.lap("merge")
    write_pairs_file(output_dir / "pairs.txt", pairs)
    database = output_dir / "database.db"
    write_database(database, image_dir, merged, camera_mode=camera_mode, camera_params=camera_params)
    clock.lap("database")
    verified = verify_matches(database, max_error=max_error, min_inliers=min_matches, num_threads=num_threads)
    clock.lap("verification")
    growth = COLMAP_GLOBAL_BA_GROWTH if global_ba_growth is None else global_ba_growth
    rounds = COLMAP_GLOBAL_BA_REFINEMENTS if global_ba_refinements is None else global_ba_refinements
    local_rounds = COLMAP_LOCAL_BA_REFINEMENTS if local_ba_refinements is None else local_ba_refinements
    first_angle = COLMAP_INIT_MIN_TRI_ANGLE if init_angle is None else float(init_angle)
    sparse = output_dir / "sparse"

    def map_into(folder: Path, **options) -> ReconstructionSummary:
        """``run_mapping`` of this database into ``folder``, with the options every mapping here shares."""
        return run_mapping(
            database, image_dir, folder, num_threads=num_threads, max_error=max_error,
            global_ba_growth=growth, fixed_intrinsics=camera_params is not None, global_ba_refinements=rounds,
            ba_tolerance=ba_tolerance, tracks_per_view=tracks_per_view,
            global_filter_error=global_filter_error, map_share=map_share, ba_strategy=ba_strategy,
            ba_gauge=ba_gauge, local_ba_refinements=local_rounds, **options,
        )

    summary = map_into(sparse, release_intrinsics=prior_intrinsics, mapper=mapper,
                       init_min_tri_angle=first_angle)
    clock.lap("mapping")
    if (summary.num_registered == 0 and retry_init_angle is not None and mapper == "incremental"
            and retry_init_angle < first_angle):  # from the same angle it would repeat the mapping
        logger.info("the mapping registered nothing: again from a %g degree initial bound", retry_init_angle)
        summary = map_into(sparse, init_min_tri_angle=retry_init_angle, release_intrinsics=prior_intrinsics)
        clock.lap("mapping_retry")
    n_keypoints = sum(len(kp) for kp in merged.keypoints.values())
    if (collapse_share and camera_params is None and not prior_intrinsics and summary.num_registered > 0
            and collapsed(summary.num_points3D, n_keypoints, collapse_share)):
        logger.info("the model has %d 3D points for %d keypoints: mapping again on the prior intrinsics",
                    summary.num_points3D, n_keypoints)
        again = output_dir / "sparse-prior"
        retry = map_into(again, init_min_tri_angle=summary.init_min_tri_angle, release_intrinsics=True,
                         mapper=mapper)
        summary = keep_larger(summary, retry, sparse, again, collapsed_points3D=summary.num_points3D)
        clock.lap("mapping_prior_retry")
    if (partial_share and mapper == "incremental"
            and partially_registered(summary.num_registered, summary.num_images, partial_share)):
        logger.info("the mapping registered %d of %d images: mapping again with the global mapper",
                    summary.num_registered, summary.num_images)
        again = output_dir / "sparse-global"
        retry = map_into(again, release_intrinsics=summary.prior_intrinsics, mapper="global")
        summary = keep_larger(summary, retry, sparse, again, partial_registered=summary.num_registered,
                              collapsed_points3D=summary.collapsed_points3D)  # what the retries before found
        clock.lap("mapping_global_retry")
    return merged, verified, summary


def keep_larger(first: ReconstructionSummary, retry: ReconstructionSummary, sparse: Path, again: Path,
                **note) -> ReconstructionSummary:
    """Of two mappings on disk (``first`` in the folder ``sparse``, ``retry`` in ``again``), keep the one
    with more registered images, then more 3D points (the first on a tie) in ``sparse``, remove the
    other folder, and return its summary with the fields ``note`` set (what the retry found)."""
    if (retry.num_registered, retry.num_points3D) > (first.num_registered, first.num_points3D):
        old = sparse.with_name(sparse.name + "-first")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(sparse, old)
        os.replace(again, sparse)
        shutil.rmtree(old)
        return dataclasses.replace(retry, path=sparse / "0", **note)
    shutil.rmtree(again)
    return dataclasses.replace(first, **note)


def partially_registered(registered: int, images: int, share: float) -> bool:
    """Whether a mapping registered fewer than ``share`` of the ``images`` in its largest model
    (docs/design.md "SfM defaults", "The global retry": street-808 registers 13 of 40 with the
    incremental mapper, every other validation mapping of today's defaults all of them)."""
    return images > 0 and registered < share * images


def collapsed(points3D: int, keypoints: int, share: float) -> bool:
    """Whether a mapped model has probably collapsed: fewer 3D points than ``share`` of the
    ``keypoints`` merged for it (a focal length that drifted while few views were registered;
    docs/design.md "SfM defaults", round 14 and the collapse retry)."""
    return keypoints > 0 and points3D < share * keypoints


def confident(pm: PairMatches, min_confidence: float) -> PairMatches:
    """``pm`` with only its matches of confidence ``min_confidence`` or more (itself at 0)."""
    if min_confidence <= 0:
        return pm
    keep = pm.confidence >= min_confidence
    return PairMatches(pm.name0, pm.name1, pm.keypoints0[keep], pm.keypoints1[keep], pm.confidence[keep])


class StageClock:
    """Writes the seconds since the previous lap into ``timings[stage]`` (nothing when None)."""

    def __init__(self, timings: dict | None) -> None:
        self.timings, self.t = timings, time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[stage] = now - self.t
        self.t = now
