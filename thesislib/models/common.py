"""Convolutional building blocks shared by the YOLO families (thesis §3.1.3, §3.1.4).

The YOLOv5 release-v5.0 primitives (Jocher et al., ultralytics/yolov5, GPL-3.0; re-written
here from the published architecture, not copied) that YOLOv5, YOLOv7
(``models/yolov7_blocks.py``) and the Swin head block (``models/yolo_head.C3STR``) all build
on: one conv-BN-act with auto-padding (:class:`ConvBNAct`, YOLOv5's ``Conv``), the residual
:class:`Bottleneck` and the cross-stage-partial :class:`C3`. ``fuse_conv_bn`` folds BatchNorm
into the preceding convolution for inference. A block one family uses lives with it:
``Focus`` and ``SPP`` in ``yolov5.py``, ELAN and the other YOLOv7 blocks in ``yolov7_blocks.py``.
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn

__all__ = ["Bottleneck", "C3", "ConvBNAct", "auto_pad", "fuse_conv_bn", "make_divisible"]


def auto_pad(kernel_size: int, dilation: int = 1) -> int:
    """'Same' padding for an odd kernel: output size = input size / stride."""
    return dilation * (kernel_size - 1) // 2


def make_divisible(channels: float, divisor: int = 8) -> int:
    """``channels`` rounded up to a multiple of ``divisor`` (the width-multiple rule of YOLOv5)."""
    return int(-(-channels // divisor) * divisor)


def fuse_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A convolution with bias equal to ``bn(conv(x))`` in eval mode.

    ``y = gamma (W x + b - mu) / sqrt(var + eps) + beta``, so the folded weight is
    ``W gamma / sqrt(var + eps)`` and the bias ``beta + (b - mu) gamma / sqrt(var + eps)``.
    """
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                      conv.padding, conv.dilation, conv.groups, bias=True).to(conv.weight.device)
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    with torch.no_grad():
        fused.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        fused.bias.copy_(bn.bias + (bias - bn.running_mean) * scale)
    return fused


class ConvBNAct(nn.Module):
    """Conv2d (no bias) -> BatchNorm -> SiLU, padded so that only the stride shrinks the map.

    BatchNorm uses ``eps=1e-3, momentum=0.03``, the values YOLOv5 sets on every BN layer.

    Args:
        in_chans, out_chans: channels.
        kernel_size, stride, groups, dilation: of the convolution.
        act: ``True`` for SiLU, ``False`` for none, or a module.
    """

    def __init__(self, in_chans: int, out_chans: int, kernel_size: int = 1, stride: int = 1,
                 groups: int = 1, dilation: int = 1, act: bool | nn.Module = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_chans, out_chans, kernel_size, stride,
                              auto_pad(kernel_size, dilation), dilation, groups, bias=False)
        self.bn: nn.Module = nn.BatchNorm2d(out_chans, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU() if act is True else (act if isinstance(act, nn.Module) else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))

    def fuse(self) -> None:
        """Fold the BatchNorm into the convolution (inference only; idempotent)."""
        if isinstance(self.bn, nn.BatchNorm2d):
            self.conv, self.bn = fuse_conv_bn(self.conv, self.bn), nn.Identity()


class Bottleneck(nn.Module):
    """1x1 then 3x3 ConvBNAct with a residual connection when shapes allow (ResNet style).

    Args:
        attn: optional module applied to the 3x3 output before the residual sum (the
            "SE inside every C3" variant of §3.1.3 puts an SE block here).
    """

    def __init__(self, in_chans: int, out_chans: int, shortcut: bool = True, expansion: float = 0.5,
                 attn: nn.Module | None = None) -> None:
        super().__init__()
        hidden = int(out_chans * expansion)
        self.cv1 = ConvBNAct(in_chans, hidden, 1)
        self.cv2 = ConvBNAct(hidden, out_chans, 3)
        self.attn = attn if attn is not None else nn.Identity()
        self.add = shortcut and in_chans == out_chans

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.attn(self.cv2(self.cv1(x)))
        return x + y if self.add else y


class C3(nn.Module):
    """CSP block with three convolutions (CSPNet, Wang et al. 2020; YOLOv5's ``C3``).

    The input is split into two 1x1 branches; one runs through ``middle`` (by default
    ``depth`` bottlenecks), the other bypasses it; both are concatenated and mixed by a
    1x1 convolution. The bypass is what cuts parameters and FLOPs (§3.1.3).

    Args:
        in_chans, out_chans: channels.
        depth: number of bottlenecks in the middle branch.
        shortcut: residual connections inside the bottlenecks (off in the neck).
        middle: builds the middle branch from its channel count, replacing the
            bottlenecks (e.g. a Swin stage for the Transformer head, Eq. 3.25–3.28).
        attn: builds an attention module per bottleneck from its channel count.
    """

    def __init__(self, in_chans: int, out_chans: int, depth: int = 1, shortcut: bool = True,
                 expansion: float = 0.5, middle: Callable[[int], nn.Module] | None = None,
                 attn: Callable[[int], nn.Module] | None = None) -> None:
        super().__init__()
        hidden = int(out_chans * expansion)
        self.cv1 = ConvBNAct(in_chans, hidden, 1)
        self.cv2 = ConvBNAct(in_chans, hidden, 1)
        self.cv3 = ConvBNAct(2 * hidden, out_chans, 1)
        if middle is not None:
            self.m = middle(hidden)
        else:
            self.m = nn.Sequential(*(Bottleneck(hidden, hidden, shortcut, 1.0,
                                                attn(hidden) if attn else None) for _ in range(depth)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.cv3(torch.cat([self.m(self.cv1(x)), self.cv2(x)], dim=1))  # [B, 2 hidden, H, W]
