#!/usr/bin/env python3
"""Build the ``real`` pose benchmark: fetch the real scenes, reconstruct them with COLMAP, pick pairs.

For every scene of :data:`affineformer.data.real.SCENES` (or ``--only``; the ``train`` scene is what
the ``real`` training source reads, the others are the benchmark): ``pip download`` (or
``apt-get download``) its archive, read the video frames or photos, run pycolmap (SIFT, matching,
incremental mapping with
bundle adjustment, undistortion; needs ``pip install -e ".[sfm]"``) and select the pose pairs
(``PairRule``). Prints each reconstruction's registered/total images, points and mean reprojection
error, and writes them to ``CACHE/manifest.json``. Built scenes are reused (``--force`` rebuilds).
About 3 minutes on 2 cores for the benchmark scenes, 4 more for the train scene.

Usage::

    python scripts/build_real_benchmark.py [--cache ~/.cache/affineformer/real] [--only SCENE ...]
    affineformer eval pose --benchmark real --split test --methods affineformer,sift
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from affineformer.data.real import SCENES
from affineformer.data.real.build import DEFAULT_CACHE, build
from affineformer.errors import UserError


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="output folder (default: %(default)s)")
    p.add_argument("--only", nargs="+", default=None, help="scene names (default: all)")
    p.add_argument("--force", action="store_true", help="rebuild scenes that exist")
    p.add_argument("--list", action="store_true", help="list the scenes and exit")
    args = p.parse_args(argv)
    if args.list:
        for s in SCENES:
            print(f"{s.name:24s} {s.split:5s} {s.spec:24s} {s.licence}")
        return 0
    names = {s.name for s in SCENES}
    unknown = sorted(set(args.only or ()) - names)
    if unknown:
        print(
            f"error: unknown scene {unknown[0]!r}; expected one of {', '.join(sorted(names))}",
            file=sys.stderr,
        )
        return 2
    scenes = [s for s in SCENES if args.only is None or s.name in args.only]
    try:
        manifest = build(scenes, args.cache.expanduser(), force=args.force)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (RuntimeError, FileNotFoundError) as exc:  # a failed download or a changed archive
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    print(f"wrote {args.cache.expanduser() / 'manifest.json'} ({len(manifest['scenes'])} scenes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
