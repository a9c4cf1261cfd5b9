"""Convolutional building blocks shared by the YOLO families (thesis §3.1.3, §3.1.4).

The YOLOv5 release-v5.0 primitives (Jocher et al., ultralytics/yolov5, GPL-3.0; re-written
here from the published architecture, not copied): one conv-BN-act with auto-padding
(:class:`ConvBNAct`, YOLOv5's ``Conv``), the residual :class:`Bottleneck`, the
cross-stage-partial :class:`C3`, the space-to-depth :class:`Focus` stem and the
spatial-pyramid :class:`SPP`. YOLOv7 (chapter 4) builds its blocks from the same
``ConvBNAct``: :class:`ELAN`, the :class:`MPTransition` downsampling, :class:`SPPCSPC`, the
re-parameterisable :class:`RepConv` and the implicit layers of its head (:class:`ImplicitConv`).
``fuse_conv_bn`` folds BatchNorm into the preceding convolution for inference.
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn

__all__ = ["Bottleneck", "C3", "ConvBNAct", "ELAN", "Focus", "ImplicitAdd", "ImplicitConv", "ImplicitMul",
           "MPTransition", "RepConv", "SPP", "SPPCSPC", "auto_pad", "fuse_conv_bn", "make_divisible"]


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


class Focus(nn.Module):
    """Space-to-depth stem: every 2x2 pixel block becomes 4 channels, then a ConvBNAct.

    The YOLOv5 v5.0 stem; it halves the resolution without losing a pixel.
    """

    def __init__(self, in_chans: int, out_chans: int, kernel_size: int = 3) -> None:
        super().__init__()
        self.conv = ConvBNAct(4 * in_chans, out_chans, kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.cat([x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]],
                      dim=1)  # [B, 4C, H/2, W/2]
        return self.conv(x)


class SPP(nn.Module):
    """Spatial pyramid pooling (He et al. 2015) as in YOLOv5 v5.0: max pools of sizes 5, 9, 13
    at stride 1 beside the identity, concatenated, between two 1x1 convolutions."""

    def __init__(self, in_chans: int, out_chans: int, kernels: tuple[int, ...] = (5, 9, 13)) -> None:
        super().__init__()
        hidden = in_chans // 2
        self.cv1 = ConvBNAct(in_chans, hidden, 1)
        self.cv2 = ConvBNAct(hidden * (len(kernels) + 1), out_chans, 1)
        self.pools = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in kernels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        return self.cv2(torch.cat([x] + [pool(x) for pool in self.pools], dim=1))  # [B, 4 hidden, H, W]


# --- YOLOv7 blocks (Wang, Bochkovskiy & Liao 2022, WongKinYiu/yolov7, GPL-3.0; re-written
# from the published architecture, chapter 4, §3.1.4) --------------------------------------

Activation = Callable[[], nn.Module]


class ELAN(nn.Module):
    """Efficient Layer Aggregation Network block (YOLOv7 §3.1): two 1x1 branches, the second
    feeding a chain of ``depth`` 3x3 convolutions; the two branches and every ``step``-th
    output of the chain (counted back from its end) are concatenated and mixed by a 1x1
    convolution. Every path from input to output is short, which is the "gradient path"
    design the thesis credits YOLOv7 with (§3.1.4).

    The released models use three settings: yolov7's backbone ``depth=4, step=2`` (and its
    neck's "ELAN-W" ``depth=4, step=1`` with a half-width chain), yolov7x ``depth=6,
    step=2``, yolov7-tiny ``depth=2, step=1``. (E-ELAN, the grouped expand-shuffle-merge form
    of the paper, appears only in YOLOv7-E6E, which the thesis does not use.)

    Args:
        in_chans, out_chans: channels.
        hidden: channels of the two 1x1 branches.
        chain_chans: channels of the 3x3 chain (default ``hidden``).
        act: builds each convolution's activation.
    """

    def __init__(self, in_chans: int, out_chans: int, hidden: int, chain_chans: int | None = None,
                 depth: int = 4, step: int = 2, act: Activation = nn.SiLU) -> None:
        super().__init__()
        chain_chans = chain_chans or hidden
        assert 1 <= step <= depth, "step must be in [1, depth]"
        self.cv1 = ConvBNAct(in_chans, hidden, 1, act=act())
        self.cv2 = ConvBNAct(in_chans, hidden, 1, act=act())
        self.chain = nn.ModuleList(ConvBNAct(hidden if i == 0 else chain_chans, chain_chans, 3, act=act())
                                   for i in range(depth))
        self.taken = tuple(range(depth - 1, -1, -step))  # chain indices, last first
        self.cv3 = ConvBNAct(2 * hidden + len(self.taken) * chain_chans, out_chans, 1, act=act())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.cv1(x), self.cv2(x)
        links, y = [], b
        for conv in self.chain:
            y = conv(y)
            links.append(y)
        return self.cv3(torch.cat([links[i] for i in self.taken] + [b, a], dim=1))  # [B, sum, H, W]


class MPTransition(nn.Module):
    """YOLOv7's MP downsampling: a 2x2 max-pool then a 1x1 convolution beside a 1x1 then a
    3x3 stride-2 convolution, concatenated: ``[B, C, H, W] -> [B, 2 hidden, H/2, W/2]``."""

    def __init__(self, in_chans: int, hidden: int, act: Activation = nn.SiLU) -> None:
        super().__init__()
        self.pool = nn.MaxPool2d(2, 2)
        self.pool_conv = ConvBNAct(in_chans, hidden, 1, act=act())
        self.cv1 = ConvBNAct(in_chans, hidden, 1, act=act())
        self.cv2 = ConvBNAct(hidden, hidden, 3, 2, act=act())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.cat([self.cv2(self.cv1(x)), self.pool_conv(self.pool(x))], dim=1)
        return y  # [B, 2 hidden, H/2, W/2]


class SPPCSPC(nn.Module):
    """SPP inside a CSP block (YOLOv7's ``SPPCSPC``): one 1x1 branch bypasses; the other runs
    3x3 and 1x1 convolutions, max pools of 5, 9, 13 beside the identity, a 1x1 and a 3x3;
    both branches are concatenated and mixed by a 1x1. ``light`` drops the three inner
    convolutions (yolov7-tiny's SPP block)."""

    def __init__(self, in_chans: int, out_chans: int, kernels: tuple[int, ...] = (5, 9, 13),
                 light: bool = False, act: Activation = nn.SiLU) -> None:
        super().__init__()
        hidden = out_chans
        self.cv1 = ConvBNAct(in_chans, hidden, 1, act=act())
        self.bypass = ConvBNAct(in_chans, hidden, 1, act=act())
        self.pre = nn.Identity() if light else nn.Sequential(ConvBNAct(hidden, hidden, 3, act=act()),
                                                             ConvBNAct(hidden, hidden, 1, act=act()))
        self.pools = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in kernels)
        self.cv5 = ConvBNAct(hidden * (len(kernels) + 1), hidden, 1, act=act())
        self.post = nn.Identity() if light else ConvBNAct(hidden, hidden, 3, act=act())
        self.cv7 = ConvBNAct(2 * hidden, out_chans, 1, act=act())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pre(self.cv1(x))
        y = torch.cat([y] + [pool(y) for pool in self.pools], dim=1)  # [B, 4 hidden, H, W]
        y = self.post(self.cv5(y))
        return self.cv7(torch.cat([y, self.bypass(x)], dim=1))  # [B, 2 hidden, H, W]


class RepConv(nn.Module):
    """Re-parameterisable convolution (RepVGG, Ding et al. 2021) as YOLOv7's head uses it.

    Training form: ``act(BN(conv3x3(x)) + BN(conv1x1(x)) [+ BN(x)])``, the identity branch
    only when ``in_chans == out_chans`` and ``stride == 1``. :meth:`fuse` folds the three
    linear branches into one 3x3 convolution with bias: each BN into its convolution
    (:func:`fuse_conv_bn`), the 1x1 kernel zero-padded to the 3x3 centre, the identity as a
    centred unit kernel. The sum of convolutions is the convolution of the summed kernels,
    so the outputs do not change.
    """

    def __init__(self, in_chans: int, out_chans: int, kernel_size: int = 3, stride: int = 1,
                 act: bool | nn.Module = True) -> None:
        super().__init__()
        assert kernel_size % 2 == 1, "RepConv needs an odd kernel (the 1x1 sits at its centre)"
        bn = lambda c: nn.BatchNorm2d(c, eps=1e-3, momentum=0.03)  # noqa: E731
        self.dense = nn.Sequential(nn.Conv2d(in_chans, out_chans, kernel_size, stride,
                                             auto_pad(kernel_size), bias=False), bn(out_chans))
        self.pointwise = nn.Sequential(nn.Conv2d(in_chans, out_chans, 1, stride, bias=False), bn(out_chans))
        self.identity = bn(in_chans) if in_chans == out_chans and stride == 1 else None
        self.reparam: nn.Conv2d | None = None
        self.act = nn.SiLU() if act is True else (act if isinstance(act, nn.Module) else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.reparam is not None:
            return self.act(self.reparam(x))
        y = self.dense(x) + self.pointwise(x)
        return self.act(y + self.identity(x) if self.identity is not None else y)

    @torch.no_grad()
    def fuse(self) -> None:
        """Merge the branches into ``self.reparam`` (inference only; idempotent)."""
        if self.reparam is not None:
            return
        dense = fuse_conv_bn(*self.dense)
        pointwise = fuse_conv_bn(*self.pointwise)
        k = dense.kernel_size[0] // 2
        dense.weight[:, :, k, k] += pointwise.weight[:, :, 0, 0]
        dense.bias += pointwise.bias
        if self.identity is not None:
            unit = nn.Conv2d(dense.in_channels, dense.out_channels, 1, bias=False).to(dense.weight)
            unit.weight.copy_(torch.eye(dense.out_channels).view(*unit.weight.shape))
            identity = fuse_conv_bn(unit, self.identity)
            dense.weight[:, :, k, k] += identity.weight[:, :, 0, 0]
            dense.bias += identity.bias
        self.reparam, self.dense, self.pointwise, self.identity = dense, None, None, None


class ImplicitAdd(nn.Module):
    """YOLOR's implicit knowledge added to a feature map (YOLOv7's ``ImplicitA``): a learnt
    ``[1, C, 1, 1]`` offset, initialised near 0."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.implicit = nn.Parameter(torch.empty(1, channels, 1, 1).normal_(0.0, 0.02))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.implicit


class ImplicitMul(nn.Module):
    """YOLOR's implicit knowledge multiplied in (YOLOv7's ``ImplicitM``): a learnt
    ``[1, C, 1, 1]`` scale, initialised near 1."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.implicit = nn.Parameter(torch.empty(1, channels, 1, 1).normal_(1.0, 0.02))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.implicit


class ImplicitConv(nn.Module):
    """One level of YOLOv7's ``IDetect``: ``ImplicitMul(conv(ImplicitAdd(x)))``.

    :meth:`fuse` folds both into the convolution: ``W (x + a) + b = W x + (W a + b)``, then
    ``m (W x + b') = (m W) x + m b'``.
    """

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        assert conv.bias is not None and conv.kernel_size == (1, 1), "a 1x1 convolution with bias"
        self.add = ImplicitAdd(conv.in_channels)
        self.conv = conv
        self.mul = ImplicitMul(conv.out_channels)

    @property
    def bias(self) -> torch.Tensor:
        """The convolution's bias (what ``Detect``'s prior initialisation writes)."""
        return self.conv.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.add is None:
            return self.conv(x)
        return self.mul(self.conv(self.add(x)))

    @torch.no_grad()
    def fuse(self) -> None:
        """Fold the implicit layers into the convolution (inference only; idempotent)."""
        if self.add is None:
            return
        weight = self.conv.weight[:, :, 0, 0]  # [C_out, C_in]
        self.conv.bias += weight @ self.add.implicit.flatten()
        scale = self.mul.implicit.flatten()  # [C_out]
        self.conv.weight *= scale.view(-1, 1, 1, 1)
        self.conv.bias *= scale
        self.add, self.mul = None, None
