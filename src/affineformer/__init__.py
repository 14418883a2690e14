"""AffineFormer: affine-based deformable attention and selective fusion for semi-dense matching.

- :class:`Matcher` / :class:`MatchResult` (:mod:`affineformer.inference`): the matcher layer, images
  in, matches in original-image pixels out, with the inference strategies around the network;
- :func:`build_model` (:mod:`affineformer.weights`): the network of :mod:`affineformer.model` (the
  paper's Fig. 2) with shipped or given weights.
"""

from .errors import UserError

__version__ = "0.1.0"

__all__ = ["MatchResult", "Matcher", "UserError", "__version__", "build_model"]


def __getattr__(name: str):  # lazy imports keep `import affineformer` light
    if name == "build_model":
        from .weights import build_model

        return build_model
    if name in ("Matcher", "MatchResult"):
        from . import inference

        return getattr(inference, name)
    raise AttributeError(name)
