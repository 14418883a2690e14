"""Scale search (issue 20; an inference strategy of the matcher layer, not in the paper).

A coarse-grid matcher learns the scale changes it was trained on (about x2 here); a close/far pair
(one image a 3-4x zoom into the other) defeats its first pass, so the prewarp never gets a transform
to work with. With ``scale="search"`` the :class:`~affineformer.Matcher` also matches the pair with
one of the two images reduced by each factor of :data:`FACTORS` (the other at its own size), keeps
the candidate whose matches hold the most fundamental-matrix inliers
(:func:`affineformer.inference.prewarp.verified_inliers`; ties go to the earlier candidate, so a pair
of equal scale stays as it is), and when a reduced candidate wins, uses its matches, mapped back to
the full images, as the first pass of the prewarp: the second pass then runs at full resolution on
the warped pair. Without a prewarp (or when its gate keeps the first pass) the reduced pass's
matches are returned.

The limit is the common content, not the factor: in a x4 zoom of a 640 px image the shared part of
the wider view is 160 px, 20 coarse cells across, too few for the network to match reliably
(on the bundled pair zoomed to x2.8 in all the search finds 3726 correct matches where the default
finds none; at x4.2 no candidate matches). Reducing the zoomed image instead of enlarging the other
keeps the search cheap: each candidate costs less than a full pass.
"""

from __future__ import annotations

#: Reduction factors tried for either image (one image at a time).
FACTORS = (0.5, 0.3)


def candidates(factors: tuple[float, ...] = FACTORS) -> list[tuple[float, float]]:
    """``(scale0, scale1)`` pairs in order of preference: ``(1, 1)``, then each factor on image 0,
    then on image 1."""
    return [(1.0, 1.0)] + [(f, 1.0) for f in factors] + [(1.0, f) for f in factors]
