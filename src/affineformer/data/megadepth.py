"""MegaDepth pairs in the LoFTR-family preprocessed layout.

A scene-info ``.npz`` (``allow_pickle``) holds ``image_paths`` and ``depth_paths`` (relative to the
data root, ``None`` for unused images), ``intrinsics`` ``(n, 3, 3)`` at original resolution,
``poses`` ``(n, 4, 4)`` world-to-camera and ``pair_infos``: entries ``((i, j), overlap,
central_matches)``. Depth files are ``.h5`` with dataset ``depth`` (metres, 0 = unknown).

Each image is read in grayscale, its longest side resized to ``img_resize`` with each side floored
to a multiple of ``df``, then (``img_padding``) zero-padded bottom-right to a square of side
``ceil(img_resize / df) * df`` so that every sample of a dataset has the same size. Depth is
resized (nearest) to the resized image and padded the same way; K is scaled per axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from ..errors import UserError
from .common import (
    collect_npz,
    depth_sample,
    load_npz,
    pad_bottom_right,
    padded_side,
    read_depth_h5,
    read_gray,
    relative_pose,
    resize_depth,
    resize_image,
    resized_size,
    scale_intrinsics,
)


def _as_str(p: object) -> str:
    """Path entry of a scene info (str, bytes or numpy string) -> str."""
    return p.decode() if isinstance(p, bytes) else str(p)


@dataclass(frozen=True)
class SceneInfo:
    """One scene-info file: per-image arrays and the kept pairs ``(n_pairs, 2)`` with overlaps."""

    name: str
    image_paths: list
    depth_paths: list
    intrinsics: np.ndarray
    poses: np.ndarray
    pairs: np.ndarray
    overlaps: np.ndarray


def load_scene_info(path: str | Path, min_overlap: float = 0.0, max_overlap: float = 1.0) -> SceneInfo:
    """Read a scene-info ``.npz`` and keep pairs with ``min_overlap <= overlap <= max_overlap``."""
    path = Path(path)
    z = load_npz(path)
    missing = {"image_paths", "intrinsics", "poses", "pair_infos"} - set(z)
    if missing:
        raise UserError(f"scene info {path} lacks keys {sorted(missing)}")
    pairs, overlaps = [], []
    for info in z["pair_infos"]:
        try:
            (i, j), overlap = info[0], float(info[1])
        except (TypeError, ValueError, IndexError) as exc:
            raise UserError(f"bad pair_infos entry in {path}: {info!r}") from exc
        if min_overlap <= overlap <= max_overlap:
            pairs.append((int(i), int(j)))
            overlaps.append(overlap)
    n = len(z["image_paths"])
    depth_paths = list(z["depth_paths"]) if "depth_paths" in z else [None] * n
    return SceneInfo(
        name=path.stem,
        image_paths=list(z["image_paths"]),
        depth_paths=depth_paths,
        intrinsics=np.asarray(z["intrinsics"], dtype=np.float64),
        poses=np.asarray(z["poses"], dtype=np.float64),
        pairs=np.asarray(pairs, dtype=np.int64).reshape(-1, 2),
        overlaps=np.asarray(overlaps, dtype=np.float64),
    )


class MegaDepthDataset(Dataset):
    """MegaDepth image pairs -> depth-path sample dicts (``docs/conventions.md``).

    Args:
        root: data root; ``image_paths`` are relative to it.
        scene_info: a scene-info ``.npz``, a folder of them, or a list of both.
        depth_root: root of ``depth_paths`` (default ``root``).
        min_overlap, max_overlap: keep pairs whose overlap score lies in this closed range.
        img_resize: longest side after resizing (None: original size).
        df: divisibility factor of each side (8 or 32).
        img_padding: pad to a square of side ``ceil(img_resize / df) * df``.
        load_depth: read the depth maps (False: all-zero depth, e.g. for test sets without depth).
        max_pairs_per_scene: randomly keep at most this many pairs per scene file (seeded by ``seed``).
    Attributes:
        pair_scene: ``(len,)`` int array, scene-file index of each item (for scene-balanced sampling).
    """

    def __init__(
        self,
        root: str | Path,
        scene_info: str | Path | Sequence[str | Path],
        depth_root: str | Path | None = None,
        min_overlap: float = 0.0,
        max_overlap: float = 1.0,
        img_resize: int | None = 840,
        df: int = 8,
        img_padding: bool = True,
        load_depth: bool = True,
        max_pairs_per_scene: int | None = None,
        seed: int = 0,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise UserError(f"MegaDepth root not found: {self.root}")
        self.depth_root = Path(depth_root) if depth_root is not None else self.root
        self.img_resize, self.df, self.img_padding, self.load_depth = img_resize, df, img_padding, load_depth
        rng = np.random.default_rng(seed)
        self.scenes: list[SceneInfo] = []
        items: list[tuple[int, int]] = []
        for s, path in enumerate(collect_npz(scene_info, "MegaDepth scene info")):
            info = load_scene_info(path, min_overlap, max_overlap)
            idx = np.arange(len(info.pairs))
            if max_pairs_per_scene is not None and len(idx) > max_pairs_per_scene:
                idx = np.sort(rng.choice(idx, max_pairs_per_scene, replace=False))
            self.scenes.append(info)
            items.extend((s, int(k)) for k in idx)
        self.items = items
        self.pair_scene = np.asarray([s for s, _ in items], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.items)

    def _load_view(
        self, info: SceneInfo, i: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple]:
        """-> image, mask, depth (network size), K (network size), scale (sx, sy)."""
        rel = info.image_paths[i]
        if rel is None:
            raise UserError(f"scene {info.name}: image {i} has no path")
        img = read_gray(self.root / _as_str(rel))
        h, w = img.shape
        new_w, new_h = resized_size(w, h, self.img_resize, self.df)
        sx, sy = w / new_w, h / new_h
        img = resize_image(img, (new_w, new_h))
        if self.load_depth and info.depth_paths[i] is not None:
            depth = read_depth_h5(self.depth_root / _as_str(info.depth_paths[i]))
            if depth.shape != (h, w):  # depth at another resolution than the image: rescale anyway
                depth = resize_depth(depth, (w, h))
            depth = resize_depth(depth, (new_w, new_h))
        else:
            depth = np.zeros((new_h, new_w), dtype=np.float32)
        if self.img_padding:
            side = padded_side(self.img_resize, w, h, self.df)
            img, mask = pad_bottom_right(img, (side, side))
            depth, _ = pad_bottom_right(depth, (side, side))
        else:
            mask = np.ones(img.shape, dtype=bool)
        K = scale_intrinsics(info.intrinsics[i], sx, sy)
        return img, mask, depth, K, (sx, sy)

    def __getitem__(self, index: int) -> dict:
        s, k = self.items[index]
        info = self.scenes[s]
        i, j = info.pairs[k]
        img0, mask0, d0, K0, sc0 = self._load_view(info, int(i))
        img1, mask1, d1, K1, sc1 = self._load_view(info, int(j))
        T_0to1 = relative_pose(info.poses[i], info.poses[j])
        names = (_as_str(info.image_paths[i]), _as_str(info.image_paths[j]))
        return depth_sample(
            "megadepth", names, (img0, img1), (mask0, mask1), (d0, d1), (K0, K1), T_0to1, (sc0, sc1)
        )
