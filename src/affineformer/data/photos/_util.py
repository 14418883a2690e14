"""Small helpers shared by the photo modules: progress output, hashing, atomic writes."""

from __future__ import annotations

import hashlib
import os


def log(msg: str) -> None:
    """Print a progress line at once (the fetch script's only output)."""
    print(msg, flush=True)


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_if_changed(path: str, data: bytes) -> bool:
    """Write `data` to `path` (atomically, via ``path + ".tmp"``) unless it already holds it.

    Returns whether the file was written.
    """
    if os.path.exists(path):
        with open(path, "rb") as f:
            if f.read() == data:
                return False
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
    return True
