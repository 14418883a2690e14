"""The deterministic train / held-out split of the photo groups.

Every source image (or panorama) is a *group* ``<package>/<name>``; a group is held out when
``int(sha256("affineformer-photos-v1:" + group)[:8], 16) % 100 < 15`` or when it is in
:data:`PINNED_HELDOUT`. All pieces cut from one group share its split, and the rule depends on the
name only, so adding a source never moves an existing photo between sets.
"""

from __future__ import annotations

import hashlib

SPLIT_SALT = "affineformer-photos-v1"
HELDOUT_PERCENT = 15
# Groups forced into the held-out split whatever their hash: the README demo pair
# (src/affineformer/assets/sample*.jpg) is cut from this photo, so it must never be trained on.
PINNED_HELDOUT = frozenset({"lomiri-wallpapers-16.04/life_by_Aitzol_Berasategi"})

# The rule as written into the manifest's ``split_rule`` field.
SPLIT_RULE = (f"group '<package>/<name>' is held out iff int(sha256('{SPLIT_SALT}:' + "
              f"group)[:8], 16) % 100 < {HELDOUT_PERCENT} or group in PINNED_HELDOUT; "
              "all files of a group share its split")


def split_of(group: str) -> str:
    """'heldout' or 'train' for a group key '<package>/<name>' (see the module docstring)."""
    if group in PINNED_HELDOUT:
        return "heldout"
    v = int(hashlib.sha256(f"{SPLIT_SALT}:{group}".encode()).hexdigest()[:8], 16) % 100
    return "heldout" if v < HELDOUT_PERCENT else "train"
