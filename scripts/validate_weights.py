#!/usr/bin/env python3
"""Compare a candidate weights file with the shipped one on validation pairs, under a fixed rule.

    python scripts/validate_weights.py CANDIDATE.safetensors [--baseline PATH] [--pose-pairs 48]
        [--homography-pairs 24] [--output runs/validate-weights.json]

Both files run as the shipped matcher (the baseline's inference metadata, which is written into the
candidate file first when it differs; precision "auto"), in one process, on validation data only:
the real ``val`` scenes (scripts/build_real_benchmark.py), rendered scenes of stream 777 and
homographies of the training photos of stream 777 (``--stream`` picks another; never the
benchmarks' streams or the held-out photos). The rule of docs/design.md "Real footage in training"
decides: the candidate wins if its real-val pose AUC@10 is at least ``--min-gain`` (1.0) higher,
its rendered pose AUC@10 at most ``--pose-slack`` (2.0) lower and its photo-homography AUC@3px at
most ``--homography-slack`` (1.0) lower. Exit status 0 either way; the verdict is the last line.

A candidate of another variant (``full`` against the shipped ``light``, from its file's config)
keeps its own inference defaults, since the baseline's are fitted to another network (a file without
any runs with the paper's settings). ``--keep-candidate-defaults`` does the same for a candidate of
the baseline's variant: for a candidate whose threshold and confidence map were refitted on the same
pairs as the baseline's (``scripts/calibrate_confidence.py --write`` on a copy), so that both are
tuned alike (docs/design.md "Real footage in training", the result of round 17).

An inference round judges a matcher option instead of new tensors: ``--candidate-option KEY=VALUE``
(repeatable; for example ``min_confidence=0.5``) builds the candidate with that option of
:func:`affineformer.methods.build_method`, and the candidate file may be the baseline itself.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def verdict(
    base: dict, cand: dict, min_gain: float, pose_slack: float, homography_slack: float, stream: int = 777
) -> tuple[bool, list[str]]:
    """Whether ``cand`` beats ``base`` under the rule, and one line per criterion.

    ``base`` / ``cand``: ``{"real-val": {"auc@10": ...}, "rendered-777": {...},
    "photo-homography-777": {"auc@3px": ...}}`` (``stream`` in the last two names).
    """
    checks = [
        ("real-val", "auc@10", lambda d: d >= min_gain, f">= +{min_gain:g}"),
        (f"rendered-{stream}", "auc@10", lambda d: d >= -pose_slack, f">= -{pose_slack:g}"),
        (f"photo-homography-{stream}", "auc@3px", lambda d: d >= -homography_slack,
         f">= -{homography_slack:g}"),
    ]
    ok, lines = True, []
    for bench, key, test, need in checks:
        diff = cand[bench][key] - base[bench][key]
        passed = bool(test(diff))
        ok &= passed
        lines.append(f"{bench:22s} {key:8s} {base[bench][key]:5.1f} -> {cand[bench][key]:5.1f} "
                     f"({diff:+.1f}, needs {need}): {'pass' if passed else 'FAIL'}")
    return ok, lines


def candidate_defaults(
    baseline: dict, candidate: dict, same_variant: bool, keep: bool
) -> tuple[dict | None, str]:
    """Which inference defaults the candidate runs with: ``(to_write, message)``.

    ``baseline`` / ``candidate``: the two files' inference metadata. ``to_write`` is the baseline's
    metadata when it must be written into the candidate (same variant, ``keep`` off, metadata
    differing), else None; ``message`` says what was decided ("" when nothing is to say).
    """
    shown = str({k: v for k, v in candidate.items() if k != "confidence_calibration"})
    if not same_variant:
        return None, f"the candidate is of another variant: it keeps its own inference defaults {shown}"
    if keep:
        note = ("" if "confidence_calibration" in candidate or "confidence_calibration" not in baseline
                else " (it has no confidence map, the baseline has one)")
        return None, f"the candidate keeps its own inference defaults {shown}{note}"
    if candidate != baseline:
        return dict(baseline), "wrote the baseline's inference defaults into the candidate"
    return None, ""


def parse_options(items: list[str]) -> dict:
    """``["KEY=VALUE", ...]`` -> ``{KEY: VALUE}``, each value read as JSON where it parses (numbers,
    booleans, null), else kept as a string; a ValueError names an item without ``=`` or a key not in
    :data:`affineformer.methods.AFFINEFORMER_OPTIONS` (``build_method`` ignores unknown names, so a
    misspelt one would silently judge the baseline against itself)."""
    from affineformer.methods import AFFINEFORMER_OPTIONS

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--candidate-option needs KEY=VALUE, got {item!r}")
        if key not in AFFINEFORMER_OPTIONS:
            known = ", ".join(AFFINEFORMER_OPTIONS)
            raise ValueError(f"--candidate-option: unknown matcher option {key!r} (one of {known})")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("candidate", help="the candidate .safetensors file")
    ap.add_argument("--baseline", default=None, help="default: the shipped weights")
    ap.add_argument("--pose-pairs", type=int, default=48)
    ap.add_argument("--homography-pairs", type=int, default=24)
    ap.add_argument("--min-gain", type=float, default=1.0)
    ap.add_argument("--pose-slack", type=float, default=2.0)
    ap.add_argument("--homography-slack", type=float, default=1.0)
    ap.add_argument("--cache-dir", default=str(Path("~/.cache/affineformer/validation").expanduser()))
    ap.add_argument("--output", default=None, help="write both results as JSON here")
    ap.add_argument("--stream", type=int, default=777,
                    help="seed of the rendered and photo-homography validation pairs (default 777)")
    ap.add_argument("--keep-candidate-defaults", action="store_true",
                    help="a candidate of the baseline's variant keeps its own inference metadata "
                         "(for a candidate refitted like the baseline) instead of the baseline's")
    ap.add_argument("--candidate-option", action="append", default=[], metavar="KEY=VALUE",
                    help="build the candidate with this matcher option (repeatable)")
    args = ap.parse_args(argv)
    try:
        options = parse_options(args.candidate_option)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    from affineformer.errors import UserError
    from affineformer.evaluation.benchmarks import evaluate_validation, validation_benchmarks
    from affineformer.methods import build_method
    from affineformer.weights import (
        default_weights_path,
        read_inference_defaults,
        read_variant,
        set_inference_defaults,
    )

    try:
        baseline = Path(args.baseline) if args.baseline else default_weights_path("light")
        candidate = Path(args.candidate)
        if not candidate.is_file():
            raise UserError(f"candidate weights not found: {candidate}")
        inference = read_inference_defaults(baseline)
        variants = {label: read_variant(path) or "light"
                    for label, path in (("baseline", baseline), ("candidate", candidate))}
        to_write, message = candidate_defaults(
            inference, read_inference_defaults(candidate), variants["candidate"] == variants["baseline"],
            args.keep_candidate_defaults)
        if to_write is not None:
            set_inference_defaults(candidate, to_write)
        if message:
            print(f"{message} ({variants['candidate']}, {candidate})")
        benches = validation_benchmarks(args.pose_pairs, args.homography_pairs, False, args.cache_dir,
                                        seed=args.stream)
        methods = []
        for label, path, extra in (("baseline", baseline, {}), ("candidate", candidate, options)):
            m = build_method("affineformer", variant=variants[label], weights=str(path), **extra)
            m.name = label
            methods.append(m)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"baseline {baseline}\ncandidate {candidate}\ninference defaults (baseline): "
          + ", ".join(f"{k}={v}" for k, v in inference.items() if k != "confidence_calibration")
          + (f"\ncandidate options: {options}" if options else ""), flush=True)
    results = evaluate_validation(benches, methods)
    ok, lines = verdict(results["baseline"], results["candidate"], args.min_gain, args.pose_slack,
                        args.homography_slack, args.stream)
    print("\n".join(lines))
    if args.output:
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        Path(args.output).write_text(json.dumps(results, indent=1))
    print(f"verdict: {'the candidate replaces the baseline' if ok else 'the baseline stays'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
