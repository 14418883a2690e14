#!/usr/bin/env python3
"""Decide ``affineformer reconstruct``'s defaults (issue 19) on validation sequences, under the rule
of docs/design.md "SfM defaults".

    python scripts/validate_sfm_defaults.py [--families room,street,plaza] [--frames 40]
        [--seed 777] [--weights default] [--output runs/sfm-defaults] [--only-combined ARGS] [--size WxH]
        [--round N] [--combined-kind accuracy|speed|either] [--sequences FAMILY[:SEED],...]

Renders the sequences of stream ``--seed`` (never the benchmark's 150004), then runs ``reconstruct``
with its current defaults and with each candidate of :data:`ROUNDS` on every sequence, and
COLMAP's SIFT pipeline for reference (the candidates of ``--round``, default the latest).
Candidates whose matches are the defaults' (they change only
what happens after matching) reuse the defaults' match cache, and their end-to-end time counts the
matching of the run that made it. One line per candidate (pooled pairwise AUC@5/10/20, median
rotation error, registered images, seconds end to end), then one verdict line per candidate and
the combination the rule adopts. ``--only-combined "ARGS"`` runs the defaults and one candidate of
those options only (the rule's check of the combination).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import shlex
import shutil
import sys
from pathlib import Path

PAIRS = "sequential:5"  # the rule's pairs scheme

#: round -> name -> (reconstruct options, kind); "accuracy" candidates must gain AUC@5, "speed" ones
#: must save time at (almost) the same AUC@5, "either" ones pass as one or the other (docs/design.md
#: "SfM defaults"). Each round runs on the defaults the rounds before it adopted.
ROUNDS: dict[int, dict[str, tuple[list[str], str]]] = {
    1: {
        "refine-tracks-1": (["--refine-tracks", "1"], "accuracy"),
        "min-confidence-0.8": (["--min-confidence", "0.8"], "accuracy"),
        "prewarp-none": (["--prewarp", "none"], "speed"),
    },
    2: {
        "refine-tracks-1": (["--refine-tracks", "1"], "accuracy"),
        "quantum-4-refine": (["--quantum", "4", "--refine-tracks", "1"], "accuracy"),
        "quantum-8-refine": (["--quantum", "8", "--refine-tracks", "1"], "accuracy"),
        "prewarp-none": (["--prewarp", "none"], "accuracy"),
    },
    3: {
        "max-error-1.5": (["--max-error", "1.5"], "accuracy"),
        "max-error-2": (["--max-error", "2"], "accuracy"),
    },
    4: {
        "max-error-1": (["--max-error", "1"], "accuracy"),
        "refine-tracks-1": (["--refine-tracks", "1"], "accuracy"),
    },
    5: {
        "keypoint-stride-2": (["--keypoint-stride", "2"], "speed"),
        "refine-tracks-2": (["--refine-tracks", "2"], "accuracy"),
    },
    6: {
        "coarse-tracks": (["--coarse-tracks"], "either"),
        "coarse-tracks-refine-2": (["--coarse-tracks", "--refine-tracks", "2"], "either"),
    },
    7: {
        "extend-tracks": (["--extend-tracks"], "accuracy"),
        "keypoint-stride-1": (["--keypoint-stride", "1"], "accuracy"),
    },
    8: {
        "global-ba-growth-1.4": (["--global-ba-growth", "1.4"], "speed"),
        "global-ba-growth-2": (["--global-ba-growth", "2"], "speed"),
    },
    9: {  # all three set --extend-views: at most one is adopted (the highest AUC@5; ties: listed first)
        "extend-views-2": (["--extend-views", "2"], "speed"),
        "extend-views-4-passes-2": (["--extend-views", "4", "--refine-passes", "2"], "speed"),
        "extend-views-4": (["--extend-views", "4"], "speed"),
    },
    10: {  # re-judges round 9's choice on more sequences (docs/design.md "SfM defaults", round 10)
        "extend-views-0": (["--extend-views", "0"], "revert"),
    },
    11: {  # a final filter of the refined tracks; at most one is adopted (the higher AUC@5; ties: the looser)
        "final-max-error-0.75": (["--final-max-error", "0.75"], "accuracy"),
        "final-max-error-0.5": (["--final-max-error", "0.5"], "accuracy"),
    },
    12: {  # round 11's better candidate on four new sequences, as a nearly free one
        "final-max-error-0.5": (["--final-max-error", "0.5"], "free"),
    },
    13: {  # a tighter final filter, repeated until it settles (chosen on two development sequences)
        "final-max-error-0.3-passes-3": (["--final-max-error", "0.3", "--final-passes", "3"], "deficit"),
    },
    14: {  # the mapping on the cameras' prior intrinsics, freed afterwards (round 13's street-788)
        "map-prior-intrinsics": (["--map-prior-intrinsics"], "deficit-accuracy"),
    },
    15: {  # round 13's candidate on new sequences, with the collapse retry in the defaults
        "final-max-error-0.3-passes-3": (["--final-max-error", "0.3", "--final-passes", "3"], "deficit"),
    },
    16: {  # a robust adjustment of the final model before round 13's filter (outdoor sequences)
        "final-robust-cauchy-0.25-filter-0.3-passes-3": (
            ["--final-robust", "cauchy:0.25", "--final-max-error", "0.3", "--final-passes", "3"],
            "deficit-accuracy"),
    },
    17: {  # faster bundle adjustments (issue 19's time bar); at most one is adopted (the higher AUC@5); the
        # second try judged the second alone (--only-combined) and adopted it
        "ba-tolerance-1e-6": (["--ba-tolerance", "1e-6"], "speed"),
        "ba-tolerance-1e-6-global-ba-refinements-1": (
            ["--ba-tolerance", "1e-6", "--global-ba-refinements", "1"], "speed"),
    },
    20: {  # the mapping on a third of the tracks; both set --map-share: at most one is adopted (the higher
        # AUC@5; ties: the first)
        "map-share-0.33": (["--map-share", "0.33"], "speed"),
        "map-share-0.33-refine-passes-2": (["--map-share", "0.33", "--refine-passes", "2"], "speed"),
    },
    21: {  # the bundle adjustments after the mapping with a free gauge and the dogleg; both set them: at
        # most one is adopted (the higher AUC@5; ties: the first)
        "ba-free-dogleg": (["--ba-gauge", "free", "--ba-strategy", "dogleg"], "speed"),
        "ba-free-dogleg-refine-passes-2": (
            ["--ba-gauge", "free", "--ba-strategy", "dogleg", "--refine-passes", "2"], "speed"),
    },
    22: {  # round 21's second candidate again, on new sequences run one at a time on both threads
        "ba-free-dogleg-refine-passes-2": (
            ["--ba-gauge", "free", "--ba-strategy", "dogleg", "--refine-passes", "2"], "speed"),
    },
    23: {  # the extension into two views with round 21's solver, and with two refiner passes, both on one
        # shared mapping per sequence (--share-mapping); both set common options: at most one is adopted (the
        # higher AUC@5; ties: the first)
        "ba-free-dogleg-extend-views-2": (
            ["--ba-gauge", "free", "--ba-strategy", "dogleg", "--extend-views", "2"], "speed"),
        "ba-free-dogleg-extend-views-2-refine-passes-2": (
            ["--ba-gauge", "free", "--ba-strategy", "dogleg", "--extend-views", "2", "--refine-passes", "2"],
            "speed"),
    },
    24: {  # the incremental mapper: the initial pair's search from 4 degrees, and one round of each local
        # adjustment; both set --init-angle: at most one is adopted (the higher AUC@5; ties: the first)
        "init-angle-4": (["--init-angle", "4"], "speed"),
        "init-angle-4-local-ba-refinements-1": (
            ["--init-angle", "4", "--local-ba-refinements", "1"], "speed"),
    },
    25: {  # the mapping on a third of the tracks again, after round 23 made the refinement stage cheaper,
        # alone and with the initial pair's search from 4 degrees; both set --map-share: at most one is
        # adopted (the higher AUC@5; ties: the first)
        "map-share-0.33": (["--map-share", "0.33"], "speed"),
        "map-share-0.33-init-angle-4": (["--map-share", "0.33", "--init-angle", "4"], "speed"),
    },
    26: {  # the full file instead of the light one (issue 18), after the README's SfM benchmark ran with it;
        # it matches about 4x slower, so of the pooled AUC@5 deficit, at any time cost (the time is reported)
        "variant-full": (["--variant", "full"], "deficit-accuracy"),
    },
}


def after_matching() -> set[str]:
    """``reconstruct``'s option strings that do not key its match cache (``--device`` included: the
    key holds the precision it resolves to): those outside
    :data:`affineformer.commands.reconstruct.MATCHING_OPTIONS`."""
    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import MATCHING_OPTIONS

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    actions = sub.choices["reconstruct"]._actions
    return {flag for a in actions for flag in a.option_strings if a.dest not in MATCHING_OPTIONS}


#: reconstruct options that act after matching: a run differing from another only in these can
#: reuse its match cache.
AFTER_MATCHING = after_matching()
#: reconstruct options that act on the final model alone: with ``--from-final`` a run differing from the
#: defaults only in these applies them to a copy of the model of an earlier run made with FINAL_OFF.
AFTER_REFINEMENT = {"--final-max-error", "--final-passes", "--final-robust"}
#: reconstruct options that act after mapping (on the mapped model: the track refinement and
#: extension, the solver of the adjustments after the mapping, the final stages): with
#: ``--share-mapping`` a run differing from the defaults only in these refines a copy of one unrefined
#: model of the defaults' options (COLMAP maps on one thread here, so the same matches map to the same
#: model) instead of mapping again.
AFTER_MAPPING = {"--refine-tracks", "--extend-tracks", "--no-extend-tracks", "--extend-views",
                 "--refine-passes", "--ba-gauge", "--ba-strategy"} | AFTER_REFINEMENT
#: the reconstruct options of a ``--from-final`` source run: the defaults without their final stages
#: (round 16 made them defaults), so that the defaults and every candidate apply their own to one model
FINAL_OFF = ["--final-robust", "off", "--final-max-error", "0"]
MIN_GAIN = 1.0        # accuracy: pooled AUC@5 at least this much higher
SPEED_SLACK = 0.5     # speed: pooled AUC@5 at most this much lower
MIN_SAVING = 0.10     # speed: end-to-end time at least this share lower
REVERT_GAIN = 0.3     # revert (round 10): a speed choice is undone if it costs at least this much AUC@5
FREE_GAIN = 0.3       # free (round 12): pooled AUC@5 at least this much higher ...
FREE_TIME = 0.05      # ... at most this share more time end to end
DEFICIT_SHARE = 0.2   # deficit (round 13): the pooled 100 - AUC@5 at least this share smaller ...
DEFICIT_TIME = 0.10   # ... at most this share more time end to end


def matching_options(options: list[str], after: set[str] = AFTER_MATCHING) -> tuple[str, ...]:
    """The options of ``options`` that change the matches (flag and value pairs); with ``after``
    :data:`AFTER_MAPPING`, those that change the mapped model."""
    out, k = [], 0
    while k < len(options):
        flag = options[k]
        has_value = k + 1 < len(options) and not options[k + 1].startswith("--")
        if flag not in after:
            out += options[k : k + 1 + has_value]
        k += 1 + has_value
    return tuple(out)


def verdict(base: dict, cand: dict, kind: str) -> tuple[bool, str]:
    """Whether a candidate passes the rule against the defaults. ``base`` / ``cand``: ``{"auc@5",
    "seconds"}`` pooled over the validation sequences."""
    eps = 1e-9  # the bounds are inclusive; keep float rounding from deciding them
    gain = cand["auc@5"] - base["auc@5"] + eps
    saving = 1.0 - cand["seconds"] / base["seconds"] + eps
    accurate = gain >= MIN_GAIN
    fast = gain >= -SPEED_SLACK and saving >= MIN_SAVING
    shrink = 1.0 - (100.0 - cand["auc@5"]) / max(100.0 - base["auc@5"], 1e-9) + eps  # of the deficit
    deficit = f"the AUC@5 deficit {DEFICIT_SHARE:.0%} smaller (it shrinks {shrink:.1%})"
    if kind == "accuracy":
        ok, need = accurate, f"AUC@5 >= +{MIN_GAIN:g}"
    elif kind == "speed":
        ok, need = fast, f"AUC@5 >= -{SPEED_SLACK:g} and time >= {MIN_SAVING:.0%} lower"
    elif kind == "revert":  # undoes an earlier speed choice at any time, if that cost enough AUC@5
        ok, need = gain >= REVERT_GAIN, f"AUC@5 >= +{REVERT_GAIN:g}"
    elif kind == "free":  # a small gain that costs (almost) no time
        ok = gain >= FREE_GAIN and cand["seconds"] <= (1.0 + FREE_TIME) * base["seconds"] + eps
        need = f"AUC@5 >= +{FREE_GAIN:g} and time at most {FREE_TIME:.0%} higher"
    elif kind == "deficit":  # a share of what is left to 100, so that saturated sequences can show a gain
        ok = shrink >= DEFICIT_SHARE and cand["seconds"] <= (1.0 + DEFICIT_TIME) * base["seconds"] + eps
        need = f"{deficit} and time at most {DEFICIT_TIME:.0%} higher"
    elif kind == "deficit-accuracy":  # round 14: that share at any time cost
        ok, need = shrink >= DEFICIT_SHARE, deficit
    elif kind == "either":  # passes as an accuracy or as a speed candidate
        ok = accurate or fast
        need = f"AUC@5 >= +{MIN_GAIN:g}, or AUC@5 >= -{SPEED_SLACK:g} and time >= {MIN_SAVING:.0%} lower"
    else:
        raise ValueError(f"unknown kind of candidate {kind!r}")
    line = (f"AUC@5 {base['auc@5']:.1f} -> {cand['auc@5']:.1f} ({gain:+.1f}), seconds {base['seconds']:.0f} "
            f"-> {cand['seconds']:.0f} ({-saving:+.0%}); needs {need}: {'pass' if ok else 'FAIL'}")
    return ok, line


def flags(options: list[str]) -> set[str]:
    return {o for o in options if o.startswith("--")}


def combine(passed: list[str], candidates: dict, summary: dict | None = None) -> list[str]:
    """The options of the passing ``candidates`` together. Passing candidates that set a common option
    conflict: of those, the one with the highest pooled AUC@5 in ``summary`` is kept (ties: the one
    listed first)."""
    ranked = sorted(passed, key=lambda n: -(summary[n]["auc@5"] if summary else 0.0))
    kept: list[str] = []
    for name in ranked:
        if not any(flags(candidates[name][0]) & flags(candidates[k][0]) for k in kept):
            kept.append(name)
    return [opt for name in passed if name in kept for opt in candidates[name][0]]


def run_variant(seq, work: Path, options: list[str], match_dirs: dict, pairs: str = PAIRS
                ) -> tuple[dict, dict, float]:
    """``reconstruct`` with ``options`` on ``seq`` in ``work``; the match cache of an earlier run with
    the same matching options is copied in first. Returns (poses, stats, end-to-end seconds)."""
    from affineformer.evaluation import sfm

    key = matching_options(options)
    if work.exists():
        shutil.rmtree(work)
    work.parent.mkdir(parents=True, exist_ok=True)
    reused = match_dirs.get(key)
    if reused is not None:
        shutil.copytree(reused[0] / "matches", work / "matches")
    poses, stats = sfm.run_affineformer(seq, work, pairs, options)
    own = sum(v for k, v in stats.items() if k.startswith("seconds_") and k != "seconds_matching")
    matching = reused[1] if reused is not None else stats.get("seconds_matching", 0.0)
    if reused is None and (work / "matches").is_dir():
        match_dirs[key] = (work, matching)
    return poses, stats, own + matching


def mapping_run(options: list[str]) -> list[str]:
    """The options of the shared mapping run of ``options``: those that change the mapped model, and
    no refinement."""
    return [*matching_options(options, AFTER_MAPPING), "--refine-tracks", "0"]


def refine_variant(seq, mapped: tuple[Path, dict, float], work: Path, options: list[str], pairs: str = PAIRS
                   ) -> tuple[dict, dict, float]:
    """What ``reconstruct`` with ``options`` does after mapping, on a copy of the mapped model of
    ``mapped`` = (work folder of :func:`mapping_run`'s run, its stats, its end-to-end seconds): the
    track refinement and extension of ``options`` in ``work``. Returns (poses, stats, end-to-end
    seconds: the mapping run's plus the refinement's)."""
    import time

    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import colmap_log, refine_model, settle_options
    from affineformer.evaluation import sfm

    source, stats0, seconds0 = mapped
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    model = work / "sparse" / "0"
    if not (source / "sparse" / "0").is_dir():  # the mapping failed: so would the full run
        return {}, dict(stats0), seconds0
    shutil.copytree(source / "sparse" / "0", model)
    args = build_parser().parse_args([*sfm.reconstruct_argv(seq, work, pairs), *options])
    settle_options(args)
    refined = 0.0
    if args.refine_tracks > 0:
        t = time.perf_counter()
        with colmap_log(verbose=False):
            refine_model(args, seq.frames, model)
        refined = time.perf_counter() - t
    poses, stats = sfm.reconstruction_poses(model)
    stats.update({k: v for k, v in stats0.items() if k.startswith("seconds_")}, seconds_refinement=refined)
    return poses, stats, seconds0 + refined


def final_variant(seq, source: Path, work: Path, options: list[str], pairs: str = PAIRS
                  ) -> tuple[dict, dict, float]:
    """What ``reconstruct`` with ``options`` (differing from the defaults only in
    :data:`AFTER_REFINEMENT`; ``[]``: the defaults) computes, from the model of an earlier run in
    ``source`` made with :data:`FINAL_OFF` (``source/sparse/0``, the defaults' model before their
    final stages; its ``result.json`` or ``timings.json`` gives its seconds): a copy in ``work``, the
    robust bundle adjustment, the final filter and bundle adjustment that ``options`` resolve to.
    Returns (poses, stats, end-to-end seconds)."""
    import time

    from affineformer.cli import build_parser
    from affineformer.commands.reconstruct import colmap_log, final_stages, settle_options
    from affineformer.evaluation import sfm
    from affineformer.sfm.database import import_pycolmap

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    seconds0, stats0 = source_seconds(source)
    if not (source / "sparse" / "0").is_dir():  # nothing registered: nothing to filter
        return {}, stats0, seconds0
    args = build_parser().parse_args([*sfm.reconstruct_argv(seq, work, pairs), *options])
    settle_options(args)
    rec = import_pycolmap().Reconstruction(str(source / "sparse" / "0"))
    t = time.perf_counter()
    with colmap_log(verbose=False):
        final_stages(args, rec)  # what reconstruct's refine_model runs after the refinement
    seconds = time.perf_counter() - t
    (work / "sparse" / "0").mkdir(parents=True)
    rec.write(str(work / "sparse" / "0"))
    poses, stats = sfm.reconstruction_poses(rec)
    stats.update({k: v for k, v in stats0.items() if k.startswith("seconds_")}, seconds_final_filter=seconds)
    return poses, stats, seconds0 + seconds


def source_seconds(source: Path) -> tuple[float, dict]:
    """End-to-end seconds and stats of an earlier run's folder: a validation run's ``result.json``, or a
    ``reconstruct`` output's ``timings.json`` (its stages' sum)."""
    if (source / "result.json").is_file():
        doc = json.loads((source / "result.json").read_text())
        return float(doc["seconds"]), dict(doc["stats"])
    timings = json.loads((source / "timings.json").read_text())
    return float(sum(timings.values())), {f"seconds_{k}": float(v) for k, v in timings.items()}


def final_sources(spec: str, seqs) -> dict[str, Path]:
    """``--from-final``: sequence name -> the folder of its defaults' final model, from "DIR,..." (each
    ``DIR/<sequence>/defaults``, the first that has it) and "NAME=DIR" (a ``reconstruct`` output)."""
    dirs, named = [], {}
    for item in spec.split(","):
        name, eq, folder = item.partition("=")
        if eq:
            named[name] = Path(folder)
        else:
            dirs.append(Path(name))
    out = {}
    for seq in seqs:
        found = named.get(seq.name) or next((d / seq.name / "defaults" for d in dirs
                                             if (d / seq.name / "defaults" / "result.json").is_file()), None)
        if found is None:
            raise SystemExit(f"error: no final model of {seq.name} in --from-final")
        out[seq.name] = found
    return out


def sequence_list(spec: str, seed: int) -> list[tuple[str, int]]:
    """``"room,street:785"`` -> ``[("room", seed), ("street", 785)]``."""
    out = []
    for item in spec.split(","):
        family, _, own = item.strip().partition(":")
        out.append((family, int(own) if own else seed))
    return out


def pooled(seqs, results: dict) -> dict:
    from affineformer.evaluation import sfm

    rows, reg, n, secs = [], 0, 0, 0.0
    for seq in seqs:
        poses, _, seconds = results[seq.name]
        rows += sfm.pairwise_errors(seq.poses(), poses)
        reg, n, secs = reg + len(set(poses) & set(seq.names)), n + len(seq.names), secs + seconds
    return {**sfm.summarize(rows, reg, n), "seconds": secs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", default="room,street,plaza")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="640x480", help="WxH (the rule's runs: 640x480)")
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--sequences", default=None, metavar="FAMILY[:SEED],...",
                    help="instead of --families: sequences of other streams too (street:785; the work folder "
                    "and the reuse lookup are named street-785), the others of --seed")
    ap.add_argument("--weights", default="default")
    ap.add_argument("--cache-dir", default="~/.cache/affineformer/sfm")
    ap.add_argument("--output", default="runs/sfm-defaults")
    ap.add_argument("--no-sift", action="store_true", help="skip COLMAP's SIFT reference")
    ap.add_argument("--only-combined", default=None, metavar="ARGS")
    ap.add_argument("--combined-kind", choices=("accuracy", "speed", "either"), default="accuracy",
                    help="the rule that judges --only-combined (a combination with a speed candidate: speed)")
    ap.add_argument("--reuse", default=None, metavar="DIR",
                    help="an earlier --output with the same weights: its defaults' matches are reused "
                    "(their matching time counts)")
    ap.add_argument("--share-mapping", action="store_true",
                    help="variants that differ from the defaults only after mapping (AFTER_MAPPING) refine a "
                    "copy of one unrefined model instead of mapping again; their seconds count its run")
    ap.add_argument("--pool", default=None, metavar="DIR,...",
                    help="run nothing: pool the --output folders of earlier runs over parts of --sequences "
                    "(the sequences one of them completed) and judge the round on those")
    ap.add_argument("--from-final", default=None, metavar="DIR,...|NAME=DIR",
                    help="run nothing but the final-model candidates (AFTER_REFINEMENT): the defaults and "
                    "each candidate apply their final stages to the models of earlier runs made with "
                    "FINAL_OFF (DIR/<sequence>/defaults, or NAME=DIR: a reconstruct output)")
    ap.add_argument("--round", type=int, default=max(ROUNDS), choices=sorted(ROUNDS),
                    help="the candidates of this round of the rule (default: the latest)")
    args = ap.parse_args(argv)
    from affineformer.errors import UserError
    from affineformer.evaluation import sfm

    wanted = sequence_list(args.sequences or args.families, args.seed)
    if any(seed == sfm.SFM_SEED for _, seed in wanted):
        raise UserError(f"stream {sfm.SFM_SEED} is the benchmark's: choose defaults on another")
    candidates = dict(ROUNDS[args.round])
    if args.only_combined is not None:
        candidates = {"combined": (shlex.split(args.only_combined), args.combined_kind)}
    size = tuple(int(v) for v in args.size.lower().split("x"))
    render = functools.partial(sfm.render_sequence, cache=args.cache_dir, n_frames=args.frames, size=size)
    seqs = [dataclasses.replace(render(f, seed=seed), name=f if seed == args.seed else f"{f}-{seed}")
            for f, seed in wanted]
    if args.pool is not None:
        return report(*pooled_runs([Path(d) for d in args.pool.split(",")], seqs, candidates), candidates,
                      args, None)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_final is not None:
        return from_final(seqs, final_sources(args.from_final, seqs), candidates, args, out)
    common = ["--weights", args.weights]
    variants = {"defaults": []} | {name: opts for name, (opts, _) in candidates.items()}
    results: dict = {name: {} for name in variants}
    for seq in seqs:
        match_dirs: dict = {}
        if args.reuse is not None:
            earlier = Path(args.reuse) / seq.name / "defaults"
            timing = earlier / "timings.json"
            if (earlier / "matches").is_dir() and timing.is_file():
                seconds = json.loads(timing.read_text()).get("matching", 0.0)
                match_dirs[matching_options(common)] = (earlier, seconds)
        mapped = None
        if args.share_mapping:
            work = out / seq.name / "mapped"
            mapped = (work, *run_variant(seq, work, mapping_run(common), match_dirs)[1:])
        for name, opts in variants.items():
            shared = mapped is not None and matching_options(opts, AFTER_MAPPING) == ()
            run = functools.partial(refine_variant, seq, mapped) if shared else \
                functools.partial(run_variant, seq, match_dirs=match_dirs)
            results[name][seq.name] = run(out / seq.name / name, common + opts)
            save_result(out / seq.name / name, results[name][seq.name])
            print(f"{seq.name} {name}: {pooled([seq], {seq.name: results[name][seq.name]})}", flush=True)
        if not args.no_sift:
            poses, stats = sfm.run_colmap_sift(seq, out / seq.name, "sequential:5")
            seconds = sum(v for k, v in stats.items() if k.startswith("seconds_"))
            results.setdefault("colmap-sift", {})[seq.name] = (poses, stats, seconds)
    return report({name: pooled(seqs, res) for name, res in results.items()}, seqs, candidates, args, out)


def from_final(seqs, sources: dict[str, Path], candidates: dict, args, out: Path) -> int:
    """The ``--from-final`` run: each sequence's defaults and every candidate, each with its own final
    stages applied to a copy of the earlier run's model (:func:`final_variant`; the runs made with
    :data:`FINAL_OFF`), into ``out/<sequence>/<variant>/result.json``, then the report. (Before round
    16 the defaults had no final stages and the earlier runs were the defaults' own.)"""
    for name, (opts, _) in candidates.items():
        if matching_options(opts, AFTER_REFINEMENT) != ():
            raise SystemExit(f"error: {name} acts before the final model; --from-final cannot run it")
    results: dict = {"defaults": {}} | {name: {} for name in candidates}
    for seq in seqs:
        source = sources[seq.name]
        for name, (opts, _) in {"defaults": ([], ""), **candidates}.items():
            results[name][seq.name] = final_variant(seq, source, out / seq.name / name, opts)
            save_result(out / seq.name / name, results[name][seq.name])
        aucs = {n: pooled([seq], {seq.name: r[seq.name]})["auc@5"] for n, r in results.items()}
        print(f"{seq.name}: " + ", ".join(f"{n} {a:.2f}" for n, a in aucs.items()), flush=True)
    return report({name: pooled(seqs, res) for name, res in results.items()}, seqs, candidates, args, out)


def save_result(work: Path, result: tuple[dict, dict, float]) -> None:
    """``work/result.json``: one variant's poses (name -> 4x4 world-to-camera), stats and end-to-end
    seconds on one sequence, for ``--pool``."""
    poses, stats, seconds = result
    doc = {"poses": {n: [[float(v) for v in row] for row in T] for n, T in poses.items()},
           "stats": stats, "seconds": seconds}
    (work / "result.json").write_text(json.dumps(doc, default=float))


def pooled_runs(dirs: list[Path], seqs, candidates: dict) -> tuple[dict, list]:
    """The pooled summary of earlier ``--output`` folders (runs over parts of the sequences, e.g. one
    per core): the sequences of ``seqs`` that one of ``dirs`` completed (every variant's
    ``result.json``), in the order of ``seqs``. Returns (summary, those sequences)."""
    import numpy as np

    names = ["defaults", *candidates]
    results: dict = {name: {} for name in names}
    done = []
    for seq in seqs:
        found = next((d / seq.name for d in dirs if all((d / seq.name / n / "result.json").is_file()
                                                       for n in names)), None)
        if found is None:
            print(f"{seq.name}: not completed in any of the folders, left out")
            continue
        done.append(seq)
        for n in names:
            doc = json.loads((found / n / "result.json").read_text())
            poses = {k: np.array(T) for k, T in doc["poses"].items()}
            results[n][seq.name] = (poses, doc["stats"], doc["seconds"])
    if not done:
        raise SystemExit("error: no sequence completed in the given folders")
    return {name: pooled(done, res) for name, res in results.items()}, done


def report(summary: dict, seqs, candidates: dict, args, out: Path | None) -> int:
    """Print the pooled table, each candidate's verdict and what the rule adopts; write
    ``out/summary.json`` (when ``out`` is given)."""
    print(f"stream {args.seed}, {', '.join(s.name for s in seqs)} (name-N: stream N), {args.frames} frames, "
          "sequential:5")
    cols = ("auc@5", "auc@10", "auc@20", "med.rot", "reg", "seconds")
    print(f"{'variant':20s} " + " ".join(f"{c:>7s}" for c in cols))
    for name, r in summary.items():
        print(f"{name:20s} {r['auc@5']:7.1f} {r['auc@10']:7.1f} {r['auc@20']:7.1f} {r['median_rot']:7.2f} "
              f"{r['registered']:3d}/{r['images']:3d} {r['seconds']:7.0f}")
    passed = []
    for name, (_, kind) in candidates.items():
        ok, line = verdict(summary["defaults"], summary[name], kind)
        print(f"{name} ({kind}): {line}")
        passed += [name] if ok else []
    if args.only_combined is None:
        adopted = combine(passed, candidates, summary)
        print("adopt: " + (" ".join(adopted) if passed else "nothing (the defaults stay)"))
    if out is not None:
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
