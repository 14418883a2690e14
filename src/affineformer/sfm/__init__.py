"""Structure from motion with a semi-dense matcher: pairs, per-pair cache, keypoint merging,
COLMAP database, geometric verification and incremental mapping (pycolmap).

Import pycolmap through :func:`affineformer.sfm.database.import_pycolmap` (see its docstring).
"""

from .merge import MergedMatches, PairMatches, merge_matches
from .pairs import list_images, make_pairs, parse_shard, shard_pairs

__all__ = [
    "MergedMatches",
    "PairMatches",
    "list_images",
    "make_pairs",
    "merge_matches",
    "parse_shard",
    "shard_pairs",
]
