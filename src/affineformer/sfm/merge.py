"""Merge the per-pair keypoints of a semi-dense matcher into one keypoint set per image.

A detector-free matcher gives different keypoints in every pair, but COLMAP needs one keypoint list
per image and matches as index pairs into those lists. As for LoFTR in hloc, keypoints are quantised
(rounded to a grid of ``quantum`` pixels) so that the same image location found in several pairs
becomes one keypoint, and hence one track across pairs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

Pair = tuple[str, str]


@dataclass
class PairMatches:
    """Matches of one pair in original-image pixels (pixel-centre convention)."""

    name0: str
    name1: str
    keypoints0: np.ndarray  # (K, 2)
    keypoints1: np.ndarray  # (K, 2)
    confidence: np.ndarray  # (K,)


@dataclass
class MergedMatches:
    """One keypoint list per image and index matches per pair.

    Attributes:
        keypoints: image name -> ``(N, 2)`` float32 pixels: the mean of the raw keypoints that fell
            into the same quantisation cell (pixel-centre convention, not COLMAP's).
        matches: pair -> ``(M, 2)`` int64 indices into ``keypoints[name0]`` and ``keypoints[name1]``,
            one-to-one within the pair.
        scores: pair -> ``(M,)`` float32 confidence of each kept match.
    """

    keypoints: dict[str, np.ndarray]
    matches: dict[Pair, np.ndarray]
    scores: dict[Pair, np.ndarray]


def quantize_keypoints(points: np.ndarray, quantum: float) -> tuple[np.ndarray, np.ndarray]:
    """Group points by the ``quantum``-pixel cell they round to.

    Returns:
        merged: ``(N, 2)`` float32 mean position of each group, groups sorted by cell (y, then x).
        index: ``(len(points),)`` int64 group of each input point.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
    cells = np.round(points / quantum).astype(np.int64)
    _, index = np.unique(cells[:, ::-1], axis=0, return_inverse=True)
    index = index.reshape(-1)
    count = np.bincount(index)
    merged = np.stack([np.bincount(index, points[:, k]) for k in range(2)], axis=1) / count[:, None]
    return merged.astype(np.float32), index.astype(np.int64)


def one_to_one(idx0: np.ndarray, idx1: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """Indices of the matches kept so that no keypoint is used twice: for each keypoint of image 0,
    then of image 1, the most confident match survives (ties: the earlier match). Sorted ascending."""
    order = np.argsort(-np.asarray(confidence), kind="stable")
    _, first0 = np.unique(idx0[order], return_index=True)
    keep = order[np.sort(first0)]  # still in confidence order
    _, first1 = np.unique(idx1[keep], return_index=True)
    return np.sort(keep[first1])


def merge_matches(pairs: Iterable[PairMatches], quantum: float = 1.0) -> MergedMatches:
    """Merge per-pair keypoints per image, deduplicate and remap the match indices.

    Args:
        pairs: the per-pair matches; a pair given twice (in either order) is an error.
        quantum: quantisation cell in pixels (1.0 rounds to whole pixels).
    """
    if quantum <= 0:
        raise ValueError("quantum must be positive")
    pairs = list(pairs)
    seen: set[frozenset[str]] = set()
    raw: dict[str, list[np.ndarray]] = {}
    slices: list[tuple[slice, slice]] = []
    sizes: dict[str, int] = {}
    for pm in pairs:
        key = frozenset((pm.name0, pm.name1))
        if pm.name0 == pm.name1 or key in seen:
            raise ValueError(f"pair ({pm.name0}, {pm.name1}) is repeated or pairs an image with itself")
        seen.add(key)
        ranges = []
        for name, kp in ((pm.name0, pm.keypoints0), (pm.name1, pm.keypoints1)):
            kp = np.asarray(kp, dtype=np.float64).reshape(-1, 2)
            start = sizes.get(name, 0)
            raw.setdefault(name, []).append(kp)
            sizes[name] = start + len(kp)
            ranges.append(slice(start, start + len(kp)))
        slices.append((ranges[0], ranges[1]))

    keypoints: dict[str, np.ndarray] = {}
    index: dict[str, np.ndarray] = {}
    for name in sorted(raw):
        keypoints[name], index[name] = quantize_keypoints(np.concatenate(raw[name]), quantum)

    matches: dict[Pair, np.ndarray] = {}
    scores: dict[Pair, np.ndarray] = {}
    for pm, (s0, s1) in zip(pairs, slices, strict=True):
        i0, i1 = index[pm.name0][s0], index[pm.name1][s1]
        conf = np.asarray(pm.confidence, dtype=np.float32).reshape(-1)
        keep = one_to_one(i0, i1, conf)
        matches[(pm.name0, pm.name1)] = np.stack([i0[keep], i1[keep]], axis=1).astype(np.int64)
        scores[(pm.name0, pm.name1)] = conf[keep]
    return MergedMatches(keypoints=keypoints, matches=matches, scores=scores)


def stride_subsample(
    pairs: Iterable[PairMatches], stride: int, lattices: dict[str, tuple[np.ndarray, np.ndarray]]
) -> list[PairMatches]:
    """Keep the matches whose first-image keypoint lies on every ``stride``-th node of that image's
    coarse lattice (``lattices``: name -> :func:`coarse_lattice`) along both axes, the node nearest to
    it for a keypoint off the lattice: about ``1 / stride**2`` of them.

    The coarse matcher keeps the first image's keypoints at its cell centres and refines only the
    second image's, so the nodes kept depend on the image only, never on the pair: the pairs that
    share a first image keep the same keypoints of it and its tracks stay whole. (A pair whose first
    pass was replaced by a prewarped one has its first-image keypoints off the lattice; it is thinned
    by the nearest node.) ``stride`` 1 returns the pairs unchanged.
    """
    pairs = list(pairs)
    if stride < 1:
        raise ValueError("stride must be at least 1")
    if stride == 1:
        return pairs
    out = []
    for pm in pairs:
        k0 = np.asarray(pm.keypoints0, np.float64).reshape(-1, 2)
        origin, step = lattices[pm.name0]
        node = np.round((k0 - origin) / step).astype(np.int64)
        keep = np.all(node % stride == 0, axis=1)
        kp0, kp1, conf = (np.asarray(a)[keep] for a in (pm.keypoints0, pm.keypoints1, pm.confidence))
        out.append(PairMatches(pm.name0, pm.name1, kp0, kp1, conf))
    return out


def coarse_lattice(scale: tuple[float, float], stride: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """``(origin (2,), step (2,))`` in original pixels of an image's coarse cell centres: network pixel
    ``stride * c + (stride - 1) / 2`` (pixel-centre convention), with ``scale`` ``(sx, sy)`` original
    pixels per network pixel (:func:`affineformer.io.resize_to_max`)."""
    s = np.asarray(scale, np.float64)
    return (stride / 2.0) * s - 0.5, stride * s


def snap_to_lattice(points: np.ndarray, origin: np.ndarray, step: np.ndarray) -> np.ndarray:
    """``(K, 2)`` points moved to the nearest node of the lattice ``origin + step * n``."""
    points = np.asarray(points, np.float64).reshape(-1, 2)
    return (origin + np.round((points - origin) / step) * step).astype(np.float32)


def snap_pairs(
    pairs: Iterable[PairMatches], lattices: dict[str, tuple[np.ndarray, np.ndarray]]
) -> list[PairMatches]:
    """Every keypoint moved to its image's coarse cell centre (``lattices``: name -> :func:`coarse_lattice`).

    The coarse reconstruction of Detector-Free SfM (He et al., CVPR 2024): the first image's keypoints
    are cell centres already, the second image's are moved to the centre of the cell they refine
    into, so that one image's keypoints are the same cells in every pair and its tracks run through
    all its pairs; their sub-pixel positions come back with the multi-view refinement
    (:mod:`affineformer.sfm.refine`).
    """
    out = []
    for pm in pairs:
        k0 = snap_to_lattice(pm.keypoints0, *lattices[pm.name0])
        k1 = snap_to_lattice(pm.keypoints1, *lattices[pm.name1])
        out.append(PairMatches(pm.name0, pm.name1, k0, k1, np.asarray(pm.confidence)))
    return out
