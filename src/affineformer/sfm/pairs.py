"""Which image pairs to match, and how to split them into shards."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from ..errors import UserError

#: Default window of ``"sequential"``: each image is paired with this many following images.
DEFAULT_OVERLAP = 5

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


def list_images(image_dir: str | Path) -> list[str]:
    """Image files under ``image_dir`` (recursive), as sorted POSIX paths relative to it."""
    root = Path(image_dir)
    if not root.is_dir():
        raise UserError(f"image folder not found: {root}")
    names = sorted(
        p.relative_to(root).as_posix()
        for p in root.rglob("*")
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
    )
    if len(names) < 2:
        raise UserError(f"need at least 2 images in {root}, found {len(names)}")
    return names


def make_pairs(names: Sequence[str], spec: str = "exhaustive") -> list[tuple[str, str]]:
    """Image pairs for ``spec``.

    ``spec`` is one of:
      * ``"exhaustive"``: every unordered pair;
      * ``"sequential"`` or ``"sequential:N"``: each image with the next ``N`` images in sorted order
        (default 5), for videos and walk-through captures;
      * a path to a text file with one ``name0 name1`` pair per line (``#`` starts a comment).
    Pairs are unique, never pair an image with itself, and come in a deterministic order.
    """
    names = list(names)
    if spec == "exhaustive":
        return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]
    k = sequential_overlap(spec)
    if k is not None:
        n = len(names)
        return [(names[i], names[j]) for i in range(n) for j in range(i + 1, min(i + 1 + k, n))]
    path = Path(spec)
    if path.is_file():
        return read_pairs_file(path, names)
    raise UserError(f"unknown --pairs {spec!r}: use exhaustive, sequential, sequential:N or a pairs file")


def sequential_overlap(spec: str) -> int | None:
    """N of a ``"sequential"`` / ``"sequential:N"`` spec (:data:`DEFAULT_OVERLAP` without N), None for
    any other spec; UserError for N < 1."""
    m = re.fullmatch(r"sequential(?::(\d+))?", spec)
    if not m:
        return None
    k = int(m.group(1)) if m.group(1) else DEFAULT_OVERLAP
    if k < 1:
        raise UserError(f"sequential overlap must be at least 1, got {k}")
    return k


def read_pairs_file(path: Path, names: Sequence[str]) -> list[tuple[str, str]]:
    """Read ``name0 name1`` lines; names must be among ``names``; duplicates and reversed repeats dropped."""
    known = set(names)
    pairs: list[tuple[str, str]] = []
    seen: set[frozenset[str]] = set()
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise UserError(f"{path}:{lineno}: expected two image names, got {len(parts)} fields")
        a, b = parts
        for n in (a, b):
            if n not in known:
                raise UserError(f"{path}:{lineno}: image {n!r} is not in the image folder")
        key = frozenset((a, b))
        if a == b or key in seen:
            continue
        seen.add(key)
        pairs.append((a, b))
    if not pairs:
        raise UserError(f"no image pairs in {path}")
    return pairs


def parse_shard(spec: str) -> tuple[int, int]:
    """``"i/n"`` -> ``(i, n)`` with ``0 <= i < n``."""
    m = re.fullmatch(r"(\d+)/(\d+)", spec.strip())
    if not m:
        raise UserError(f"--shard must look like i/n (e.g. 0/4), got {spec!r}")
    i, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 0 <= i < n:
        raise UserError(f"--shard {spec}: need 0 <= i < n")
    return i, n


def shard_pairs(pairs: Sequence[tuple[str, str]], index: int, count: int) -> list[tuple[str, str]]:
    """Every ``count``-th pair starting at ``index``: the shards partition ``pairs``."""
    return list(pairs[index::count])
