"""Datasets returning the sample dict of ``docs/conventions.md``.

Use :func:`build_dataset`; the dataset classes and the plain generator functions
(:func:`affineformer.data.synthetic.render_pair`, :func:`affineformer.data.homography.sample_homography`)
can also be imported directly from their modules.

Keyword arguments per ``type`` (all optional unless marked *required*):

``"megadepth"`` (:class:`~affineformer.data.megadepth.MegaDepthDataset`)
    ``root`` (*required*, path: image root, ``image_paths`` of the scene info are relative to it),
    ``scene_info`` (*required*: one ``.npz``, a folder of them, or a list of both),
    ``depth_root`` (default ``root``), ``min_overlap`` (0.0), ``max_overlap`` (1.0),
    ``img_resize`` (840; ``None`` keeps the size), ``df`` (8), ``img_padding`` (True: square of side
    ``ceil(img_resize / df) * df``), ``load_depth`` (True; False gives all-zero depth),
    ``max_pairs_per_scene`` (None), ``seed`` (0, for that subsampling).
``"scannet"`` (:class:`~affineformer.data.scannet.ScanNetDataset`)
    ``root`` (*required*, folder holding ``scene%04d_%02d/``), ``index`` (*required*: ``.npz`` with
    ``name``, a folder of them, or a list), ``intrinsics`` (``intrinsics.npz`` path; None reads
    ``scene*/intrinsic/intrinsic_depth.txt``), ``img_resize`` ((640, 480) as (W, H)),
    ``intrinsics_size`` ((640, 480): the resolution K is given at), ``min_score`` (None),
    ``max_score`` (None), ``load_depth`` (True).
``"homography"`` (:class:`~affineformer.data.homography.HomographyDataset`)
    ``root`` (*required*, folder searched recursively for images), ``size`` ((640, 480) as (W, H)),
    ``length`` (None: number of images), ``seed`` (None: fresh randomness per item; an int makes
    item ``i`` deterministic), ``photometric`` (True, or a
    :class:`~affineformer.data.augment.PhotometricConfig`), ``homography`` (dict of
    :func:`~affineformer.data.homography.sample_homography` keyword arguments),
    ``crop_scale`` ((1.0, 2.0): source pixels per output pixel of view 0), ``split`` ("all" |
    "train" | "val"), ``holdout`` (0.1): files kept for "val" by a hash of their relative path;
    ``file_list`` (None): a text file of image paths relative to its folder, used instead of ``root``
    (the photo manifest's ``train.txt`` / ``heldout.txt``).
``"synthetic"`` (:class:`~affineformer.data.synthetic.SyntheticSceneDataset`)
    ``length`` (1000), ``seed`` (0), ``size`` ((320, 240) as (W, H)), ``difficulty`` (0.5, or a
    (min, max) range drawn per item), ``texture_dir`` (None: procedural textures; else a folder or
    a list of image files), ``texture_split`` ("train" | "val" | "all", default "train"),
    ``holdout`` (0.2), ``supersample`` (2), ``photometric`` (False, or True / a PhotometricConfig).
``"real"`` (:class:`~affineformer.data.real.dataset.RealTracksDataset`)
    ``root`` (the real-scene cache, default ``~/.cache/affineformer/real``), ``scenes`` (default:
    every ``train`` scene; validation and test scenes are refused), ``size`` ((384, 288) as (W, H)),
    ``zoom`` ((1.0, 1.0): per-view zoom over the fitting scale, then a random crop), ``length`` (None:
    number of pairs), ``seed`` (None), ``photometric`` (True), ``max_tracks`` (1024), ``swap`` (True).
    Sparse supervision: ``tracks0``, ``tracks1``, ``tracks_valid`` instead of depth maps.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

from ..errors import UserError

if TYPE_CHECKING:  # the package itself imports no torch: scripts/fetch_training_photos.py stays light
    from torch.utils.data import Dataset

DATASET_TYPES = ("megadepth", "scannet", "homography", "synthetic", "real")

__all__ = ["DATASET_TYPES", "build_dataset"]


def build_dataset(type: str, **kwargs: Any) -> Dataset:
    """Build a dataset by name (see the module docstring for the keyword arguments of each type).

    Every item is the sample dict of ``docs/conventions.md``. Unknown types or arguments raise
    :class:`~affineformer.errors.UserError`.
    """
    name = type.lower()
    if name == "megadepth":
        from .megadepth import MegaDepthDataset as cls
    elif name == "scannet":
        from .scannet import ScanNetDataset as cls
    elif name == "homography":
        from .homography import HomographyDataset as cls
    elif name == "synthetic":
        from .synthetic import SyntheticSceneDataset as cls
    elif name == "real":
        from .real.dataset import RealTracksDataset as cls
    else:
        raise UserError(f"unknown dataset type {type!r}; expected one of {', '.join(DATASET_TYPES)}")
    try:
        inspect.signature(cls).bind(**kwargs)
    except TypeError as exc:  # wrong or missing keyword names, e.g. from a config file
        raise UserError(f"bad arguments for dataset {name!r}: {exc}") from exc
    return cls(**kwargs)
