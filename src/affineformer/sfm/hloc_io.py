"""hloc's feature and match files (issue 19): the merged semi-dense keypoints and matches of
``affineformer reconstruct`` in the layout hloc's triangulation and localization read, and back.

Layout (as hloc writes it for its own matchers, including the dense ones such as LoFTR):

- ``features.h5``: one group per image name (a name with ``/`` makes nested groups) with
  ``keypoints`` ``(N, 2)`` float32 pixels, pixel centres at integers (hloc's convention, the one of
  docs/conventions.md; hloc adds 0.5 itself when it writes a COLMAP database), and ``image_size``
  ``(2,)`` (width, height) where known.
- ``matches.h5``: one group per pair, named by :func:`names_to_pair` (``name0/name1`` with any
  ``/`` inside a name replaced by ``-``), with ``matches0`` ``(N0,)`` int32: the index into image 1's
  keypoints of each keypoint of image 0, -1 where it has no match, and ``matching_scores0``
  ``(N0,)`` float32 (0 where unmatched).

Both files are written to a temporary name and moved into place, so no partial file is left.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import UserError
from ..io import unique_temp_path
from .merge import MergedMatches

FEATURES_FILE, MATCHES_FILE = "features.h5", "matches.h5"


def names_to_pair(name0: str, name1: str) -> str:
    """hloc's key of the pair ``(name0, name1)`` in ``matches.h5``."""
    return "/".join((name0.replace("/", "-"), name1.replace("/", "-")))


def _h5py():
    try:
        import h5py
    except ImportError:  # pragma: no cover - h5py is in the sfm extra
        raise UserError("hloc files need h5py: pip install 'affineformer[sfm]'") from None
    return h5py


def write_hloc(
    merged: MergedMatches, directory: str | Path, image_sizes: dict[str, tuple[int, int]] | None = None
) -> tuple[Path, Path]:
    """Write ``merged`` as ``directory/features.h5`` and ``directory/matches.h5`` (module docstring);
    ``image_sizes``: optional ``(width, height)`` per image name. Returns both paths."""
    h5py = _h5py()
    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"hloc export folder does not exist: {directory}")
    paths = directory / FEATURES_FILE, directory / MATCHES_FILE
    tmps = [unique_temp_path(p) for p in paths]
    try:
        with h5py.File(tmps[0], "w") as f:
            for name, kp in merged.keypoints.items():
                g = f.create_group(name)
                g.create_dataset("keypoints", data=np.asarray(kp, np.float32).reshape(-1, 2))
                if image_sizes and name in image_sizes:
                    g.create_dataset("image_size", data=np.asarray(image_sizes[name], np.int64))
        with h5py.File(tmps[1], "w") as f:
            for (name0, name1), m in merged.matches.items():
                matches0 = np.full(len(merged.keypoints[name0]), -1, np.int32)
                scores0 = np.zeros(len(merged.keypoints[name0]), np.float32)
                m = np.asarray(m, np.int64).reshape(-1, 2)
                matches0[m[:, 0]] = m[:, 1]
                scores0[m[:, 0]] = np.asarray(merged.scores[(name0, name1)], np.float32)
                g = f.create_group(names_to_pair(name0, name1))
                g.create_dataset("matches0", data=matches0)
                g.create_dataset("matching_scores0", data=scores0)
        for tmp, path in zip(tmps, paths, strict=True):
            os.replace(tmp, path)
    finally:
        for tmp in tmps:
            if tmp.exists():
                tmp.unlink()
    return paths


def read_hloc(features: str | Path, matches: str | Path, pairs: list[tuple[str, str]]) -> MergedMatches:
    """Read the ``pairs`` of hloc files into :class:`MergedMatches` (a pair stored as ``(name1,
    name0)`` is read the other way round, as hloc's ``find_pair`` does)."""
    h5py = _h5py()
    for p in (features, matches):
        if not Path(p).is_file():
            raise UserError(f"hloc file not found: {p}")
    keypoints: dict[str, np.ndarray] = {}
    out_matches, out_scores = {}, {}
    try:
        with h5py.File(features, "r") as f, h5py.File(matches, "r") as g:
            for name0, name1 in pairs:
                for name in (name0, name1):
                    if name not in keypoints:
                        if name not in f:
                            raise UserError(f"{features}: no keypoints for {name!r}")
                        keypoints[name] = np.asarray(f[name]["keypoints"], np.float32)
                key, reverse = names_to_pair(name0, name1), False
                if key not in g:
                    key, reverse = names_to_pair(name1, name0), True
                if key not in g:
                    raise UserError(f"{matches}: no matches for the pair {name0} {name1}")
                m0 = np.asarray(g[key]["matches0"], np.int64)
                s0 = np.asarray(g[key]["matching_scores0"], np.float32)
                idx = np.nonzero(m0 >= 0)[0]
                m = np.stack([idx, m0[idx]], axis=1)
                out_matches[(name0, name1)] = m[:, ::-1].copy() if reverse else m
                out_scores[(name0, name1)] = s0[idx]
    except OSError as exc:
        raise UserError(f"not a readable hloc HDF5 file: {exc}") from None
    return MergedMatches(keypoints, out_matches, out_scores)
