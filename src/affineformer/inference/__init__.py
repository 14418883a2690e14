"""The matcher layer: what is done around the network at inference.

:class:`Matcher` loads, resizes and batches images, runs the network (:mod:`affineformer.model`, the
paper's single pass) and applies the inference strategies, each switchable and each measured against
"off": the two-pass prewarp (:mod:`.prewarp`) and the weights' validated inference defaults
(docs/weights.md). Results are :class:`MatchResult` objects in original-image pixels.

This module itself imports nothing heavy, so the CLI can read the option names for its ``--help``.
"""

from __future__ import annotations

from ..options import PREWARP_MODES  # the prewarp modes (defined with the option ranges)

__all__ = ["PREWARP_MODES", "MatchResult", "Matcher"]


def __getattr__(name: str):  # lazy: Matcher imports torch
    if name in ("Matcher", "MatchResult"):
        from . import matcher

        return getattr(matcher, name)
    raise AttributeError(name)
