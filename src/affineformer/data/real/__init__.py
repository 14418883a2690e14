"""Real photographs with pseudo ground truth: the ``real`` pose benchmark and real training pairs.

Every scene comes from an archive on PyPI or a Debian package (what the project's machines reach)
and is reconstructed by COLMAP (pycolmap) with bundle adjustment; see
``docs/data_sources.md`` "Real 3D scenes". Modules by job:

- :mod:`.sources`: the scene catalogue (archive, frames, licence, train/validation/test split);
- :mod:`.pseudo_gt`: reconstruction, :class:`~.pseudo_gt.SceneModel`, pair selection;
- :mod:`.build`: fetch + reconstruct + select into the cache (``scripts/build_real_benchmark.py``);
- :mod:`.dataset`: training pairs of the ``train`` scenes with their COLMAP tracks as sparse
  correspondences (dataset type ``"real"``).

Importing this package imports neither pycolmap nor cv2.
"""

from __future__ import annotations

from .sources import SCENES, SPLITS, TRAIN, RealScene, scenes_of

__all__ = ["SCENES", "SPLITS", "TRAIN", "RealScene", "scenes_of"]
