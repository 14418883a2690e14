"""Command-line entry point ``affineformer``.

The CLI is a thin layer over the Python API. Each sub-command lives in its own module under
``affineformer.commands`` and exposes ``register(subparsers)``; that function adds its parser and sets
``func`` (called with the parsed ``argparse.Namespace``, returns an exit code). Heavy imports happen
inside ``func`` so that ``affineformer --help`` stays fast.

Exit codes: 0 success; 2 a failure the user can cause (bad input or option, a file that cannot be
read or written, out of memory): one line ``error: ...``, no traceback; 1 an internal error (a bug):
one line asking for a report, the traceback only with ``--debug``; 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import UserError

#: Sub-command modules, in the order they appear in ``--help``.
COMMAND_MODULES = ("match", "reconstruct", "train", "eval", "bench", "export")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="affineformer",
        description="AffineFormer semi-dense image matcher: match, evaluate, train, reconstruct.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Example:\n  affineformer match a.jpg b.jpg --output matches.npz --plot matches.png",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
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
    except Exception as exc:  # the one place that turns every other failure into one line
        message = user_caused(exc)
        if message is not None:
            print(f"error: {message}", file=sys.stderr)
            return 2
        if getattr(args, "debug", False):
            raise
        print(
            f"internal error: {type(exc).__name__}: {_first_line(exc)} (a bug: please report it with the "
            "command line; 'affineformer --debug ...' shows the traceback)",
            file=sys.stderr,
        )
        return 1


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else "(no message)"


def user_caused(exc: BaseException) -> str | None:
    """The one-line message of a failure the user's input or machine caused, None for a bug.

    A file that cannot be read or written (missing, permissions, disk full) and running out of memory
    (an image too large for the machine, host or GPU) are the user's to fix; everything else is ours.
    """
    if isinstance(exc, MemoryError) or type(exc).__name__ == "OutOfMemoryError":  # torch's, host or CUDA
        return (
            "out of memory: use smaller images (--max-size), a smaller batch, or a device with more memory"
        )
    if isinstance(exc, OSError) and getattr(exc, "filename", None) is not None:
        return f"{exc.strerror or type(exc).__name__}: {exc.filename}"
    if isinstance(exc, OSError) and exc.errno is not None:
        return exc.strerror or str(exc)
    return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
