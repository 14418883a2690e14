"""AffineFormer: affine-based deformable attention and selective fusion for semi-dense matching."""

from .errors import UserError

__version__ = "0.1.0"

__all__ = ["Matcher", "UserError", "__version__", "build_model"]


def __getattr__(name: str):  # lazy imports keep `import affineformer` light
    if name == "build_model":
        from .model import build_model

        return build_model
    if name == "Matcher":
        from .api import Matcher

        return Matcher
    raise AttributeError(name)
