"""Training pairs of real footage, supervised by the COLMAP tracks of its reconstruction.

A ``train`` scene of :data:`~.sources.SCENES`, built by ``scripts/build_real_benchmark.py`` into the
cache layout of :mod:`.build`, has a :class:`~.pseudo_gt.SceneModel` (undistorted pinhole cameras,
poses, and every observation ``(image, point, x, y)`` of the bundle-adjusted reconstruction) and a
list of pairs that share tracks. A pair's *sparse correspondences* are the two observations of every
3D point both images see: SIFT keypoints that COLMAP verified across the track and kept within its
reprojection threshold after bundle adjustment. There is no depth map (CPU-only COLMAP has no dense
stereo), so the ground truth of :mod:`affineformer.training.supervision` uses these points instead of
warping cell centres, and the relative pose gives the epipolar geometry for matches without a track.

The tracks are used, not the reprojections: they do not depend on the estimated focal length, which
a short hand-held video leaves ill-conditioned (docs/data_sources.md "Real 3D scenes").

Each view is resized to fit ``size`` (times a random zoom drawn per view, then a random crop of
``size``), padded bottom-right, and photometrically augmented on its own.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ...errors import UserError
from ..augment import PhotometricConfig, photometric_augment, resolve_photometric
from ..common import (
    f32,
    image_tensor,
    pad_bottom_right,
    read_gray,
    relative_pose,
    resize_image,
    scale_intrinsics,
)
from .pseudo_gt import SceneModel
from .sources import SCENES, TRAIN

#: Tracks per sample (padded with ``tracks_valid = False`` so that samples collate).
MAX_TRACKS = 1024
#: Observations farther than this (pixels) from their point's reprojection are not used as tracks.
MAX_REPROJECTION_PX = 1.0


def reprojection_errors(model: SceneModel) -> np.ndarray:
    """``(M,)`` pixel distance of every observation of ``model`` from its 3D point's projection."""
    X = np.concatenate([model.points[model.obs_point], np.ones((len(model.obs_point), 1))], axis=1)
    cam = np.einsum("mij,mj->mi", model.T_cw[model.obs_image][:, :3], X)
    proj = np.einsum("mij,mj->mi", model.K[model.obs_image], cam)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = proj[:, :2] / proj[:, 2:3]
    err = np.linalg.norm(xy - model.obs_xy, axis=1)
    return np.where((cam[:, 2] > 0) & np.isfinite(err), err, np.inf)


def _check_train_scene(name: str) -> None:
    """UserError unless ``name`` is a ``train`` scene of the catalogue (the data rule: validation
    and test scenes are never trained on)."""
    split = {s.name: s.split for s in SCENES}.get(name)
    if split is None:
        raise UserError(f"unknown real scene {name!r}; train scenes: {', '.join(train_scene_names())}")
    if split != TRAIN:
        raise UserError(
            f"real scene {name!r} is in the {split!r} split: training reads only {TRAIN!r} scenes"
        )


def train_scene_names() -> list[str]:
    """Names of the catalogue's ``train`` scenes."""
    return [s.name for s in SCENES if s.split == TRAIN]


def view_transform(
    w: int, h: int, size: tuple[int, int], zoom: float, rng: np.random.Generator
) -> tuple[tuple[int, int], tuple[float, float], tuple[int, int]]:
    """How one ``w x h`` view becomes a ``size = (W, H)`` network input.

    The image is resized by ``zoom`` times the factor that fits it into ``size`` and a random window
    of ``size`` is cropped where it is larger. Returns the resized ``(w', h')``, the original pixels
    per new pixel ``(sx, sy)`` and the crop's top-left ``(ox, oy)``: original pixel ``p`` lands at
    ``(p + 0.5) / s - 0.5 - o`` (docs/conventions.md pixel centres).
    """
    fit = min(size[0] / w, size[1] / h) * zoom
    nw, nh = max(1, round(w * fit)), max(1, round(h * fit))
    ox = int(rng.integers(0, nw - size[0] + 1)) if nw > size[0] else 0
    oy = int(rng.integers(0, nh - size[1] + 1)) if nh > size[1] else 0
    return (nw, nh), (w / nw, h / nh), (ox, oy)


def transform_points(pts: np.ndarray, scale: tuple[float, float], offset: tuple[int, int]) -> np.ndarray:
    """Original pixels ``(K, 2)`` -> network-input pixels of :func:`view_transform`."""
    return (pts + 0.5) / np.asarray(scale) - 0.5 - np.asarray(offset, dtype=np.float64)


class RealTracksDataset(Dataset):
    """Pairs of the real ``train`` scenes with their shared COLMAP tracks (dataset type ``"real"``).

    Args:
        root: the real-scene cache (default ``~/.cache/affineformer/real``).
        scenes: scene names (default: every ``train`` scene of the catalogue); any other split is
            refused.
        size: network input ``(W, H)``. zoom: range of the per-view zoom over the fitting scale (1.0:
            the whole image). length: items per epoch (default: number of pairs). seed: None -> fresh
            randomness per call; an int makes item ``i`` deterministic. photometric: as for the
            homography dataset. max_tracks: tracks kept per sample (a random subset beyond).
        swap: draw the order of the two images at random. max_reprojection_px: observations with a
            larger reprojection error in the bundle-adjusted model are left out of the tracks.
        flow: supervise ``L_flow`` from the tracks (``track_flow`` of each item); False leaves the flow
            head to the sources with dense ground truth.

    Items: ``image0``, ``image1`` ``(1, H, W)``, ``mask0``, ``mask1`` ``(H, W)``, ``K0``, ``K1``,
    ``T_0to1``, ``T_1to0`` at network resolution, ``tracks0``, ``tracks1`` ``(max_tracks, 2)`` pixels of
    the shared tracks in each image and ``tracks_valid`` ``(max_tracks,)`` bool, ``scale0``,
    ``scale1``, ``track_flow`` (bool), ``dataset_name`` ("real"), ``pair_names``. No ``depth*``:
    supervision dispatches on ``tracks0``.
    """

    def __init__(
        self,
        root: str | Path | None = None,
        scenes: list[str] | None = None,
        size: tuple[int, int] = (384, 288),
        zoom: tuple[float, float] = (1.0, 1.0),
        length: int | None = None,
        seed: int | None = None,
        photometric: bool | PhotometricConfig | dict = True,
        max_tracks: int = MAX_TRACKS,
        swap: bool = True,
        max_reprojection_px: float = MAX_REPROJECTION_PX,
        flow: bool = True,
    ) -> None:
        from .build import DEFAULT_CACHE

        self.root = Path(root).expanduser() if root else DEFAULT_CACHE
        names = list(scenes) if scenes else train_scene_names()
        if not names:
            raise UserError("the catalogue has no real train scene")
        self.models: dict[str, SceneModel] = {}
        self._obs: dict[str, list[dict[int, np.ndarray]]] = {}
        pairs: list[tuple[str, int, int]] = []
        for name in names:
            _check_train_scene(name)
            path = self.root / name / "pairs.json"
            if not path.is_file():
                raise UserError(
                    f"real train scene {name!r} is not built under {self.root}: run "
                    f"python scripts/build_real_benchmark.py --only {name}"
                )
            model = SceneModel.load(self.root / name / "model.npz")
            self.models[name] = model
            good = reprojection_errors(model) <= max_reprojection_px
            self._obs[name] = [
                {int(p): xy for p, xy in zip(model.obs_point[good & (model.obs_image == k)],
                                              model.obs_xy[good & (model.obs_image == k)], strict=True)}
                for k in range(len(model.names))
            ]
            pairs += [(name, int(p["i"]), int(p["j"])) for p in json.loads(path.read_text())["pairs"]]
        if not pairs:
            raise UserError(f"the real train scenes {', '.join(names)} have no pairs")
        order = np.random.default_rng(0).permutation(len(pairs))
        self.pairs = [pairs[k] for k in order]
        self.size = (int(size[0]), int(size[1]))
        self.zoom = (float(zoom[0]), float(zoom[1]))
        self.length = len(self.pairs) if length is None else int(length)
        self.seed = seed
        self.photometric = resolve_photometric(photometric)
        self.max_tracks = int(max_tracks)
        self.swap = swap
        self.flow = bool(flow)

    def __len__(self) -> int:
        return self.length

    def shared_tracks(self, scene: str, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixels ``(K, 2)`` in image ``i`` and in image ``j`` (original undistorted images) of the
        3D points both observe, in point order."""
        oi, oj = self._obs[scene][i], self._obs[scene][j]
        shared = sorted(set(oi) & set(oj))
        if not shared:
            return np.zeros((0, 2)), np.zeros((0, 2))
        return np.array([oi[p] for p in shared]), np.array([oj[p] for p in shared])

    def _view(self, scene: str, k: int, rng: np.random.Generator):
        model = self.models[scene]
        img = read_gray(self.root / scene / "images" / model.names[k])
        h, w = img.shape
        new, scale, offset = view_transform(w, h, self.size, rng.uniform(*self.zoom), rng)
        img = resize_image(img, new)[offset[1]: offset[1] + self.size[1], offset[0]: offset[0] + self.size[0]]
        img, mask = pad_bottom_right(img, self.size)
        if self.photometric is not None:
            img = photometric_augment(img, rng, self.photometric) * mask
        K = scale_intrinsics(model.K[k], *scale)
        K[0, 2] -= offset[0]
        K[1, 2] -= offset[1]
        return img, mask, K, scale, offset

    def __getitem__(self, index: int) -> dict:
        rng = np.random.default_rng() if self.seed is None else np.random.default_rng([self.seed, index])
        scene, i, j = self.pairs[index % len(self.pairs)]
        if self.swap and rng.random() < 0.5:
            i, j = j, i
        model = self.models[scene]
        img0, mask0, K0, s0, o0 = self._view(scene, i, rng)
        img1, mask1, K1, s1, o1 = self._view(scene, j, rng)
        x0, x1 = self.shared_tracks(scene, i, j)
        x0, x1 = transform_points(x0, s0, o0), transform_points(x1, s1, o1)
        inside = _inside(x0, mask0) & _inside(x1, mask1)
        x0, x1 = x0[inside], x1[inside]
        if len(x0) > self.max_tracks:
            keep = np.sort(rng.choice(len(x0), self.max_tracks, replace=False))
            x0, x1 = x0[keep], x1[keep]
        tracks0, tracks1 = np.zeros((self.max_tracks, 2)), np.zeros((self.max_tracks, 2))
        valid = np.zeros(self.max_tracks, dtype=bool)
        tracks0[: len(x0)], tracks1[: len(x1)], valid[: len(x0)] = x0, x1, True
        T_0to1 = relative_pose(model.T_cw[i], model.T_cw[j])
        return {
            "image0": image_tensor(img0),
            "image1": image_tensor(img1),
            "mask0": torch.from_numpy(mask0),
            "mask1": torch.from_numpy(mask1),
            "K0": f32(K0),
            "K1": f32(K1),
            "T_0to1": f32(T_0to1),
            "T_1to0": f32(np.linalg.inv(T_0to1)),
            "tracks0": f32(tracks0),
            "tracks1": f32(tracks1),
            "tracks_valid": torch.from_numpy(valid),
            "track_flow": torch.tensor(self.flow),
            "scale0": f32(s0),
            "scale1": f32(s1),
            "dataset_name": "real",
            "pair_names": (f"{scene}/{model.names[i]}", f"{scene}/{model.names[j]}"),
        }


def _inside(pts: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Whether each pixel ``(K, 2)`` lies on a True pixel of ``mask`` ``(H, W)``."""
    idx = np.floor(pts + 0.5).astype(np.int64)
    h, w = mask.shape
    ok = (idx[:, 0] >= 0) & (idx[:, 0] < w) & (idx[:, 1] >= 0) & (idx[:, 1] < h)
    out = np.zeros(len(pts), dtype=bool)
    out[ok] = mask[idx[ok, 1], idx[ok, 0]]
    return out
