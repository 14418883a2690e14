"""ScanNet pairs in the LoFTR-family layout.

An index ``.npz`` holds ``name``: rows ``(scene_id, sub_id, frame0, frame1)`` and optionally
``score``. Under the data root, scene ``scene%04d_%02d`` has ``color/N.jpg``, ``depth/N.png``
(uint16 millimetres, 0 = unknown) and ``pose/N.txt`` (4x4 camera-to-world, inverted here to
world-to-camera). Intrinsics (of the depth camera) come from an ``intrinsics.npz`` mapping scene
name to 3x3, or from the scene's ``intrinsic/intrinsic_depth.txt`` (4x4 or 3x3). Images are resized
to ``img_resize`` (640x480), no padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from torch.utils.data import Dataset

from ..errors import UserError
from .common import (
    collect_npz,
    depth_sample,
    load_npz,
    read_gray,
    relative_pose,
    resize_depth,
    resize_image,
    scale_intrinsics,
)


def scene_name(scene_id: int, sub_id: int) -> str:
    """``scene%04d_%02d`` folder name."""
    return f"scene{int(scene_id):04d}_{int(sub_id):02d}"


def read_depth_png(path: Path) -> np.ndarray:
    """ScanNet depth png (uint16 mm) -> ``(H, W)`` float32 metres."""
    if not path.is_file():
        raise UserError(f"depth file not found: {path}")
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.ndim != 2:
        raise UserError(f"cannot decode depth png: {path}")
    return d.astype(np.float32) / 1000.0


def read_pose_c2w(path: Path) -> np.ndarray:
    """Camera-to-world pose text file -> world-to-camera ``(4, 4)`` float64."""
    if not path.is_file():
        raise UserError(f"pose file not found: {path}")
    try:
        P = np.loadtxt(path, dtype=np.float64).reshape(4, 4)
    except ValueError as exc:
        raise UserError(f"bad pose file {path}: {exc}") from exc
    if not np.isfinite(P).all() or abs(np.linalg.det(P[:3, :3])) < 1e-6:
        raise UserError(f"invalid pose in {path}")
    return np.linalg.inv(P)


class ScanNetDataset(Dataset):
    """ScanNet image pairs -> depth-path sample dicts (``docs/conventions.md``).

    Args:
        root: folder holding the ``scene%04d_%02d`` folders.
        index: an index ``.npz`` (``name``, optional ``score``), a folder of them, or a list.
        intrinsics: ``intrinsics.npz`` (scene name -> 3x3); None reads ``intrinsic/intrinsic_depth.txt``.
        img_resize: output size ``(W, H)``.
        intrinsics_size: ``(W, H)`` the intrinsics refer to (ScanNet's depth camera: 640x480).
        min_score, max_score: keep pairs with ``min_score <= score <= max_score`` (needs ``score``).
        load_depth: read depth maps (False: all-zero depth).
    """

    def __init__(
        self,
        root: str | Path,
        index: str | Path | Sequence[str | Path],
        intrinsics: str | Path | None = None,
        img_resize: tuple[int, int] = (640, 480),
        intrinsics_size: tuple[int, int] = (640, 480),
        min_score: float | None = None,
        max_score: float | None = None,
        load_depth: bool = True,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise UserError(f"ScanNet root not found: {self.root}")
        self.img_resize = (int(img_resize[0]), int(img_resize[1]))
        self.intrinsics_size = (float(intrinsics_size[0]), float(intrinsics_size[1]))
        self.load_depth = load_depth
        self._K: dict[str, np.ndarray] = {}
        if intrinsics is not None:
            z = load_npz(Path(intrinsics)) if Path(intrinsics).is_file() else None
            if z is None:
                raise UserError(f"intrinsics file not found: {intrinsics}")
            self._K = {k: np.asarray(v, dtype=np.float64).reshape(3, 3) for k, v in z.items()}
        rows = []
        for path in collect_npz(index, "ScanNet index"):
            z = load_npz(path)
            if "name" not in z:
                raise UserError(f"ScanNet index {path} has no 'name' array")
            names = np.asarray(z["name"]).reshape(-1, 4).astype(np.int64)
            keep = np.ones(len(names), dtype=bool)
            if min_score is not None or max_score is not None:
                if "score" not in z:
                    raise UserError(f"ScanNet index {path} has no 'score' for score filtering")
                score = np.asarray(z["score"], dtype=np.float64).reshape(-1)
                if min_score is not None:
                    keep &= score >= min_score
                if max_score is not None:
                    keep &= score <= max_score
            rows.append(names[keep])
        self.names = np.concatenate(rows, axis=0) if rows else np.zeros((0, 4), dtype=np.int64)

    def __len__(self) -> int:
        return len(self.names)

    def intrinsics_of(self, scene: str) -> np.ndarray:
        """3x3 intrinsics of ``scene`` at ``intrinsics_size``."""
        if scene in self._K:
            return self._K[scene]
        if self._K:
            raise UserError(f"scene {scene} missing from the intrinsics file")
        path = self.root / scene / "intrinsic" / "intrinsic_depth.txt"
        if not path.is_file():
            raise UserError(f"no intrinsics for {scene}: {path} not found")
        try:
            M = np.loadtxt(path, dtype=np.float64)
        except ValueError as exc:
            raise UserError(f"bad intrinsics file {path}: {exc}") from exc
        if M.shape not in ((3, 3), (4, 4)):
            raise UserError(f"bad intrinsics shape {M.shape} in {path}")
        return M[:3, :3]

    def _load_view(self, scene: str, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
        """-> image, depth (both at ``img_resize``), world-to-camera pose, scale (sx, sy)."""
        folder = self.root / scene
        img = read_gray(folder / "color" / f"{frame}.jpg")
        h, w = img.shape
        W, H = self.img_resize
        img = resize_image(img, (W, H))
        if self.load_depth:
            depth = resize_depth(read_depth_png(folder / "depth" / f"{frame}.png"), (W, H))
        else:
            depth = np.zeros((H, W), dtype=np.float32)
        pose = read_pose_c2w(folder / "pose" / f"{frame}.txt")
        return img, depth, pose, (w / W, h / H)

    def __getitem__(self, index: int) -> dict:
        sid, sub, f0, f1 = (int(v) for v in self.names[index])
        scene = scene_name(sid, sub)
        img0, d0, P0, sc0 = self._load_view(scene, f0)
        img1, d1, P1, sc1 = self._load_view(scene, f1)
        W, H = self.img_resize
        K = scale_intrinsics(
            self.intrinsics_of(scene), self.intrinsics_size[0] / W, self.intrinsics_size[1] / H
        )
        mask = np.ones((H, W), dtype=bool)
        names = (f"{scene}/color/{f0}.jpg", f"{scene}/color/{f1}.jpg")
        return depth_sample(
            "scannet", names, (img0, img1), (mask, mask), (d0, d1), (K, K), relative_pose(P0, P1), (sc0, sc1)
        )
