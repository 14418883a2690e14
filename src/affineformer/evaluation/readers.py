"""Readers of the upstream evaluation layouts (LoFTR-family protocols), one :class:`Benchmark` each.

Each pair is resized as the protocol prescribes and its ground truth expressed in the frame in which
the protocol evaluates (``docs/conventions.md`` pixel convention throughout):

- ``megadepth-1500``: the five LoFTR test scene-info files, longest side resized to 1152, each side
  floored to a multiple of 8; matches are mapped back to original pixels,
  ``x = (x' + 0.5) * s - 0.5`` (the map of ``cv2.resize``), and evaluated with the original K.
  No square padding: it only serves batching upstream, and the model pads itself.
- ``scannet-1500``: ``test.npz`` + ``intrinsics.npz``, images resized to 640x480, evaluated there.
- ``hpatches``: ``<seq>/1.ppm .. 6.ppm`` and ``H_1_2 .. H_1_6``, short side resized to 480 and the
  homographies re-expressed in the resized frames; the 8 large sequences are dropped (540 pairs).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import UserError
from .benchmarks import Benchmark, HomographyPair, PosePair, _gray, resize_scale_matrix

MEGADEPTH_1500_SCENES = ("0015_0.1_0.3", "0015_0.3_0.5", "0022_0.1_0.3", "0022_0.3_0.5", "0022_0.5_0.7")
HPATCHES_DROPPED = (
    "i_contruction",
    "i_crownnight",
    "i_dc",
    "i_pencils",
    "i_whitebuilding",
    "v_artisans",
    "v_astronautis",
    "v_talent",
)


# ----------------------------------------------------------------------------- MegaDepth-1500


def _find_first(root: Path, candidates: Sequence[str]) -> Path | None:
    for c in candidates:
        if (root / c).exists():
            return root / c
    return None


class MegaDepth1500(Benchmark):
    """MegaDepth-1500 (see the module docstring).

    Args:
        data_root: image root; the scene infos' ``image_paths`` are relative to it.
        scene_info: a scene-info ``.npz`` or a folder of them (default: the first of
            ``megadepth_test_1500_scene_info/``, ``scene_info/``, ``index/scene_info_val_1500/`` under
            ``data_root``). In a folder, the five test files are used when present, else every ``.npz``.
        resize: longest side (1152), ``df``: divisibility of each side (8).
    """

    name, task = "megadepth-1500", "pose"

    def __init__(
        self,
        data_root: str | Path,
        scene_info: str | Path | None = None,
        resize: int = 1152,
        df: int = 8,
        max_pairs: int | None = None,
    ) -> None:
        from ..data.megadepth import MegaDepthDataset

        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"MegaDepth-1500 data root not found: {root}")
        if scene_info is None:
            found = _find_first(
                root, ("megadepth_test_1500_scene_info", "scene_info", "index/scene_info_val_1500")
            )
            if found is None:
                raise UserError(f"no scene-info folder under {root}; pass --pairs DIR_OR_NPZ")
            scene_info = found
        info_path = Path(scene_info)
        if info_path.is_dir():
            wanted = [info_path / f"{s}.npz" for s in MEGADEPTH_1500_SCENES]
            files = [p for p in wanted if p.is_file()] or sorted(info_path.glob("*.npz"))
            if not files:
                raise UserError(f"no scene-info .npz files in {info_path}")
        else:
            files = [info_path]
        self.dataset = MegaDepthDataset(
            root, [str(p) for p in files], img_resize=resize, df=df, img_padding=False, load_depth=False
        )
        keys, seen = [], set()
        for idx, (s, k) in enumerate(self.dataset.items):  # drop duplicate pairs (same two images)
            info = self.dataset.scenes[s]
            i, j = (int(v) for v in info.pairs[k])
            pair = (info.name, str(info.image_paths[i]), str(info.image_paths[j]))
            if pair not in seen:
                seen.add(pair)
                keys.append(idx)
        super().__init__(keys, max_pairs)

    def load(self, key: int) -> PosePair:
        s = self.dataset[key]
        sc0, sc1 = s["scale0"].numpy().astype(np.float64), s["scale1"].numpy().astype(np.float64)
        K0 = resize_scale_matrix(*sc0) @ s["K0"].numpy().astype(np.float64)
        K1 = resize_scale_matrix(*sc1) @ s["K1"].numpy().astype(np.float64)
        return PosePair(
            name=" ".join(s["pair_names"]),
            image0=_gray(s["image0"]),
            image1=_gray(s["image1"]),
            K0=K0,
            K1=K1,
            T_0to1=s["T_0to1"].numpy().astype(np.float64),
            scale0=sc0,
            scale1=sc1,
        )


# ----------------------------------------------------------------------------- ScanNet-1500


class ScanNet1500(Benchmark):
    """ScanNet-1500 (see the module docstring).

    Args:
        data_root: folder of the ``scene%04d_%02d`` folders.
        pairs: ``test.npz`` (default: ``data_root/test.npz`` or ``data_root/scannet_test_1500/test.npz``);
            ``intrinsics.npz`` is read beside it (or from ``data_root``).
    """

    name, task = "scannet-1500", "pose"

    def __init__(
        self, data_root: str | Path, pairs: str | Path | None = None, max_pairs: int | None = None
    ) -> None:
        from ..data.scannet import ScanNetDataset

        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"ScanNet-1500 data root not found: {root}")
        index = (
            Path(pairs)
            if pairs is not None
            else _find_first(root, ("test.npz", "scannet_test_1500/test.npz"))
        )
        if index is None or not index.is_file():
            raise UserError(f"ScanNet-1500 test.npz not found under {root}; pass --pairs FILE")
        intr = _find_first(index.parent, ("intrinsics.npz",)) or _find_first(root, ("intrinsics.npz",))
        if intr is None:
            raise UserError(f"intrinsics.npz not found beside {index} nor in {root}")
        self.dataset = ScanNetDataset(root, str(index), intrinsics=str(intr), load_depth=False)
        rows = [tuple(int(v) for v in r) for r in self.dataset.names]
        first = {}
        for i, r in enumerate(rows):
            first.setdefault(r, i)
        super().__init__(sorted(first.values()), max_pairs)

    def load(self, key: int) -> PosePair:
        s = self.dataset[key]
        return PosePair(
            name=" ".join(s["pair_names"]),
            image0=_gray(s["image0"]),
            image1=_gray(s["image1"]),
            K0=s["K0"].numpy().astype(np.float64),
            K1=s["K1"].numpy().astype(np.float64),
            T_0to1=s["T_0to1"].numpy().astype(np.float64),
        )


# ----------------------------------------------------------------------------- HPatches


def read_homography_file(path: Path) -> np.ndarray:
    """3x3 homography text file (whitespace separated) -> float64 array; UserError if malformed."""
    try:
        H = np.loadtxt(path, dtype=np.float64).reshape(3, 3)
    except (OSError, ValueError) as exc:
        raise UserError(f"bad homography file {path}: {exc}") from exc
    if not np.isfinite(H).all() or abs(np.linalg.det(H)) < 1e-12:
        raise UserError(f"degenerate homography in {path}")
    return H


class HPatches(Benchmark):
    """HPatches sequences (see the module docstring); ``short_side`` 480 (None: original size)."""

    name, task = "hpatches", "homography"

    def __init__(
        self,
        data_root: str | Path,
        short_side: int | None = 480,
        max_pairs: int | None = None,
        drop: Sequence[str] = HPATCHES_DROPPED,
    ) -> None:
        root = Path(data_root)
        if not root.is_dir():
            raise UserError(f"HPatches folder not found: {root}")
        seqs = sorted(
            p for p in root.iterdir() if p.is_dir() and (p / "1.ppm").is_file() and p.name not in drop
        )
        if not seqs:
            raise UserError(f"no HPatches sequences (<seq>/1.ppm) under {root}")
        keys = [
            (seq, k)
            for seq in seqs
            for k in range(2, 7)
            if (seq / f"{k}.ppm").is_file() and (seq / f"H_1_{k}").is_file()
        ]
        self.short_side = short_side
        super().__init__(keys, max_pairs)

    def _read(self, path: Path) -> tuple[np.ndarray, np.ndarray]:
        from ..data.common import read_gray, resize_image

        img = read_gray(path)
        h, w = img.shape
        if self.short_side is None:
            return img, np.eye(3)
        r = self.short_side / min(h, w)
        size = (int(round(w * r)), int(round(h * r)))
        return resize_image(img, size), resize_scale_matrix(w / size[0], h / size[1])

    def load(self, key) -> HomographyPair:
        seq, k = key
        img0, S0 = self._read(seq / "1.ppm")
        img1, S1 = self._read(seq / f"{k}.ppm")
        H = np.linalg.inv(S1) @ read_homography_file(seq / f"H_1_{k}") @ S0
        return HomographyPair(
            name=f"{seq.name}/1-{k}",
            image0=img0,
            image1=img1,
            H_0to1=H / H[2, 2],
            info={"illumination": seq.name.startswith("i_")},
        )
