"""CNN backbones giving the 1/8 (coarse) and 1/2 (fine) feature maps (paper Fig. 2 and supplement).

- :class:`ResNetFPN` ("full"): ResNet-18-style residual stages at 1/2, 1/4, 1/8 (as in LoFTR's
  backbone, which the paper inherits), with a top-down FPN path back to 1/2 for the fine features.
- :class:`VGGLight` ("light"): the slim VGG-style network of the supplement (~0.6 M parameters):
  plain 3x3 conv + BN + ReLU stacks, stride-2 convs between stages, and a light top-down path to 1/2.

Both map a grayscale image ``(B, 1, H, W)`` (H, W multiples of 8) to
``(coarse (B, C, H/8, W/8), fine (B, Cf, H/2, W/2))``. Convolutions run in channels-last memory
layout, weights included (same numbers, faster oneDNN / cuDNN kernels); both maps stay channels-last
(the attention stack works on the coarse one, the refinement gathers rows of channels of the fine
one).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1, kernel: int = 3) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def upsample_to(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """Bilinear x2 upsampling of ``x`` to the spatial size of ``ref`` (align_corners=False)."""
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


class BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs with a residual path)."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.shortcut(x), inplace=True)


class ResNetFPN(nn.Module):
    """ResNet-18-style FPN backbone of the full model.

    Stages (channels): stem 7x7/2 -> 1/2 (c1), 2 blocks at 1/2 (c1), 2 blocks at 1/4 (c2),
    2 blocks at 1/8 (c3); FPN merges back to 1/2.
    """

    def __init__(
        self, d_model: int = 256, fine_dim: int = 128, dims: tuple[int, int, int] = (128, 196, 256)
    ) -> None:
        super().__init__()
        c1, c2, c3 = dims
        self.stem = nn.Sequential(
            nn.Conv2d(1, c1, 7, stride=2, padding=3, bias=False), nn.BatchNorm2d(c1), nn.ReLU(inplace=True)
        )
        self.layer1 = nn.Sequential(BasicBlock(c1, c1, 1), BasicBlock(c1, c1, 1))  # 1/2
        self.layer2 = nn.Sequential(BasicBlock(c1, c2, 2), BasicBlock(c2, c2, 1))  # 1/4
        self.layer3 = nn.Sequential(BasicBlock(c2, c3, 2), BasicBlock(c3, c3, 1))  # 1/8
        self.out3 = nn.Conv2d(c3, d_model, 1, bias=False)
        self.lat2 = nn.Conv2d(c2, d_model, 1, bias=False)
        self.merge2 = nn.Sequential(
            conv_bn_relu(d_model, d_model), nn.Conv2d(d_model, c2, 3, padding=1, bias=False)
        )
        self.lat1 = nn.Conv2d(c1, c2, 1, bias=False)
        self.merge1 = nn.Sequential(conv_bn_relu(c2, c2), nn.Conv2d(c2, fine_dim, 3, padding=1, bias=False))
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)  # ~1.7x faster convs with oneDNN / cuDNN
        x1 = self.layer1(self.stem(x))
        x2 = self.layer2(x1)
        x3 = self.layer3(x2)
        coarse = self.out3(x3)
        y2 = self.merge2(self.lat2(x2) + upsample_to(coarse, x2))
        fine = self.merge1(self.lat1(x1) + upsample_to(y2, x1))
        return coarse, fine


class VGGLight(nn.Module):
    """Slim VGG-style backbone of the light variant (supplement, backbone figure).

    Decision (the figure is not in the text): plain 3x3 conv + BN + ReLU, two convs per stage with
    channels 40 (1/1), 64 (1/2), 96 (1/4), 128 (1/8), stride-2 convs between stages, and a light
    top-down path (64 channels) back to 1/2 for the fine features. ~0.65 M parameters (the paper says
    ~0.6 M) and ~250 G multiply-adds per 1152x1152 pair for the whole light model (paper: 265 G):
    most of the compute sits at high resolution where it costs few parameters.
    """

    def __init__(
        self,
        d_model: int = 128,
        fine_dim: int = 64,
        dims: tuple[int, int, int, int] = (40, 64, 96, 128),
        top_down: int = 64,
    ) -> None:
        super().__init__()
        c0, c1, c2, c3 = dims
        self.stage0 = nn.Sequential(conv_bn_relu(1, c0), conv_bn_relu(c0, c0))  # 1/1
        self.stage1 = nn.Sequential(conv_bn_relu(c0, c1, 2), conv_bn_relu(c1, c1))  # 1/2
        self.stage2 = nn.Sequential(conv_bn_relu(c1, c2, 2), conv_bn_relu(c2, c2))  # 1/4
        self.stage3 = nn.Sequential(conv_bn_relu(c2, c3, 2), conv_bn_relu(c3, c3))  # 1/8
        self.out3 = nn.Conv2d(c3, d_model, 1, bias=False)
        self.lat2 = nn.Conv2d(c2, d_model, 1, bias=False)
        self.merge2 = conv_bn_relu(d_model, top_down)
        self.lat1 = nn.Conv2d(c1, top_down, 1, bias=False)
        self.merge1 = nn.Sequential(
            conv_bn_relu(top_down, top_down), nn.Conv2d(top_down, fine_dim, 3, padding=1, bias=False)
        )
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)  # ~1.7x faster convs with oneDNN / cuDNN
        x1 = self.stage1(self.stage0(x))
        x2 = self.stage2(x1)
        x3 = self.stage3(x2)
        coarse = self.out3(x3)
        y2 = self.merge2(self.lat2(x2) + upsample_to(coarse, x2))
        fine = self.merge1(self.lat1(x1) + upsample_to(y2, x1))
        return coarse, fine


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """Inference-time re-parametrisation: every BatchNorm2d that follows a Conv2d (in a Sequential, or a
    :class:`BasicBlock`'s ``conv``/``bn`` pairs) is folded into the convolution's weights and bias and
    replaced by an identity, in place. Same function in eval mode, one pass less per layer; the module
    can then no longer be trained or load a state dict written before the fold."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    def fused(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
        out = fuse_conv_bn_eval(conv.eval(), bn.eval())
        return out.to(memory_format=torch.channels_last)

    for sub in list(module.modules()):
        if isinstance(sub, nn.Sequential):
            for k in range(len(sub) - 1):
                if isinstance(sub[k], nn.Conv2d) and isinstance(sub[k + 1], nn.BatchNorm2d):
                    sub[k], sub[k + 1] = fused(sub[k], sub[k + 1]), nn.Identity()
        elif isinstance(sub, BasicBlock):
            for i in (1, 2):
                conv, bn = getattr(sub, f"conv{i}"), getattr(sub, f"bn{i}")
                if isinstance(bn, nn.BatchNorm2d):
                    setattr(sub, f"conv{i}", fused(conv, bn))
                    setattr(sub, f"bn{i}", nn.Identity())
    return module


def build_backbone(name: str, d_model: int, fine_dim: int) -> nn.Module:
    if name == "resnet_fpn":
        return ResNetFPN(d_model, fine_dim)
    if name == "vgg_light":
        return VGGLight(d_model, fine_dim)
    raise ValueError(f"unknown backbone {name!r}")
