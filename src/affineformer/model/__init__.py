"""The AffineFormer network (paper Fig. 2), one module per idea, in the order of the figure:

``backbone`` (CNN, 1/8 and 1/2 features) -> ``position_encoding`` -> interleaved self / cross blocks
(``transformer``: ``attention`` (global attention at 1/32, FFN), ``flow`` (eq. 7), ``affine_field``
(eqs. 8-12), ``local_attention`` (deformable attention), ``fusion`` (eq. 13)) -> ``matching``
(dual softmax + mutual nearest neighbours at 1/8) -> ``refinement`` (correlation refinement at 1/2);
``sampling`` reads feature maps at continuous positions for both; ``affineformer`` is the module that
chains them; ``config`` holds its hyper-parameters and the paper's presets.

Nothing here imports OpenCV, NumPy or the rest of the package beyond the pure helpers of
:mod:`affineformer.geometry` and :class:`affineformer.errors.UserError`.
"""

from .affineformer import AffineFormer, coarse_mask, pad_image
from .config import PRESETS, ModelConfig, model_config

__all__ = ["PRESETS", "AffineFormer", "ModelConfig", "coarse_mask", "model_config", "pad_image"]
