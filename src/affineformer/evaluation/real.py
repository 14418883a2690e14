"""The ``real`` pose benchmark: real photographs with COLMAP pseudo ground truth (or exact rectified
calibration), split by scene, plus pairs of different scenes that must not match.

Built by ``scripts/build_real_benchmark.py`` into a cache (:mod:`affineformer.data.real.build`).
Each pair is shown to every method with the longest side resized to :data:`RESIZE` (no side is
enlarged) and evaluated in the frame of the undistorted image with its own ``K``; matches are mapped
back with ``x = (x' + 0.5) * s - 0.5``.

Non-overlap pairs (``info["overlap"] = False``, no pose): one image of one scene against one image of
another scene of the same split, :data:`NONOVERLAP_PER_SCENE_PAIR` per pair of scenes, evenly over the
images. They carry no pose and no AUC; the runner reports the mean number of matches a method
returns on them.
"""

from __future__ import annotations

import json
from itertools import combinations
from pathlib import Path

import numpy as np

from ..errors import UserError
from .benchmarks import Benchmark, PosePair, subsample

RESIZE = 640
NONOVERLAP_PER_SCENE_PAIR = 3


class RealPose(Benchmark):
    """``real`` (see the module docstring).

    Args:
        root: the cache of ``build_real_benchmark.py`` (default ``~/.cache/affineformer/real``).
        split: "val", "test" or "all" (scenes by :data:`affineformer.data.real.SCENES`).
        nonoverlap: include the non-overlap pairs.
    """

    name, task = "real", "pose"

    def __init__(
        self,
        root: str | Path | None = None,
        split: str = "test",
        max_pairs: int | None = None,
        nonoverlap: bool = True,
        resize: int = RESIZE,
    ) -> None:
        from ..data.real import scenes_of
        from ..data.real.build import DEFAULT_CACHE

        self.root = Path(root).expanduser() if root else DEFAULT_CACHE
        try:
            scenes = scenes_of(split)
        except ValueError as exc:
            raise UserError(str(exc)) from None
        self.split, self.resize = split, resize
        self.name = f"real-{split}"
        self._models: dict = {}
        keys: list[tuple] = []
        built = []
        for s in scenes:
            path = self.root / s.name / "pairs.json"
            if not path.is_file():
                raise UserError(
                    f"real scene {s.name!r} is not built under {self.root}: run "
                    f"python scripts/build_real_benchmark.py{'' if root is None else ' --cache ' + str(root)}"
                )
            doc = json.loads(path.read_text())
            keys += [(s.name, p["i"], s.name, p["j"]) for p in doc["pairs"]]
            built.append(s.name)
        if nonoverlap:
            for a, b in combinations(built, 2):
                na, nb = len(self._model(a).names), len(self._model(b).names)
                ia = subsample(list(range(na)), NONOVERLAP_PER_SCENE_PAIR)
                ib = subsample(list(range(nb)), NONOVERLAP_PER_SCENE_PAIR)
                keys += [(a, i, b, j) for i, j in zip(ia, ib, strict=False)]
        super().__init__(keys, max_pairs)

    def _model(self, scene: str):
        from ..data.real.pseudo_gt import SceneModel

        if scene not in self._models:
            self._models[scene] = SceneModel.load(self.root / scene / "model.npz")
        return self._models[scene]

    def _image(self, scene: str, i: int) -> tuple[np.ndarray, np.ndarray]:
        from ..data.common import read_gray, resize_image, resized_size

        img = read_gray(self.root / scene / "images" / self._model(scene).names[i])
        h, w = img.shape
        size = resized_size(w, h, self.resize if max(w, h) > self.resize else None, 1)
        return resize_image(img, size), np.array([w / size[0], h / size[1]])

    def load(self, key: tuple) -> PosePair:
        a, i, b, j = key
        ma, mb = self._model(a), self._model(b)
        image0, s0 = self._image(a, i)
        image1, s1 = self._image(b, j)
        same = a == b
        name = (
            f"{a}/{ma.names[i]}-{mb.names[j]}" if same else f"nonoverlap/{a}:{ma.names[i]}-{b}:{mb.names[j]}"
        )
        return PosePair(
            name=name,
            image0=image0,
            image1=image1,
            K0=ma.K[i],
            K1=mb.K[j],
            T_0to1=ma.relative_pose(i, j) if same else None,
            scale0=s0,
            scale1=s1,
            info={"overlap": same, "scene": a if same else f"{a}+{b}"},
        )
