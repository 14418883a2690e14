"""Command-line entry point ``affineformer``.

The CLI is a thin layer over the Python API. Each sub-command lives in its own module under
``affineformer.commands`` and exposes ``register(subparsers)``; that function adds its parser and sets
``func`` (called with the parsed ``argparse.Namespace``, returns an exit code). Heavy imports happen
inside ``func`` so that ``affineformer --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import UserError

#: Sub-command modules, in the order they appear in ``--help``.
COMMAND_MODULES = ("match", "reconstruct", "train", "eval", "bench")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="affineformer",
        description="AffineFormer semi-dense image matcher: match, evaluate, train, reconstruct.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Example:\n  affineformer match a.jpg b.jpg --output matches.npz --plot matches.png",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(f"affineformer.commands.{name}")
        except ModuleNotFoundError as exc:  # a command whose module is not written yet
            if exc.name != f"affineformer.commands.{name}":
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
