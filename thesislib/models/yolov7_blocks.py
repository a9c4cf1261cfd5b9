"""The YOLOv7 blocks (thesis §3.1.4): ELAN, the MP transition, SPPCSPC, RepConv, the implicit layers.

YOLOv7 by C.-Y. Wang, A. Bochkovskiy and H.-Y. M. Liao (2022; WongKinYiu/yolov7, GPL-3.0,
``models/common.py``); re-written from the published architecture, not copied. Each is built
from the ``ConvBNAct`` of ``models/common.py`` (YOLOv5's ``Conv``, which YOLOv7 keeps):
:class:`ELAN`, the :class:`MPTransition` downsampling, :class:`SPPCSPC`, the
re-parameterisable :class:`RepConv` and the implicit layers of its head (:class:`ImplicitConv`).
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn as nn

from thesislib.models.common import ConvBNAct, auto_pad, fuse_conv_bn

__all__ = ["ELAN", "Implicit", "ImplicitConv", "MPTransition", "RepConv", "SPPCSPC"]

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


class Implicit(nn.Module):
    """YOLOR's implicit knowledge: a learnt ``[1, C, 1, 1]`` offset added to a feature map
    (``op="add"``, YOLOv7's ``ImplicitA``, initialised near 0) or a scale multiplied in
    (``op="mul"``, YOLOv7's ``ImplicitM``, initialised near 1)."""

    def __init__(self, channels: int, op: str) -> None:
        super().__init__()
        if op not in ("add", "mul"):
            raise ValueError(f"op={op!r}: 'add' (ImplicitA) or 'mul' (ImplicitM)")
        self.op = op
        self.implicit = nn.Parameter(torch.empty(1, channels, 1, 1).normal_(0.0 if op == "add" else 1.0, 0.02))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.implicit if self.op == "add" else x * self.implicit

    def extra_repr(self) -> str:
        return f"{self.implicit.shape[1]}, op={self.op!r}"


class ImplicitConv(nn.Module):
    """One level of YOLOv7's ``IDetect``: ``Implicit(op="mul")(conv(Implicit(op="add")(x)))``.

    :meth:`fuse` folds both into the convolution: ``W (x + a) + b = W x + (W a + b)``, then
    ``m (W x + b') = (m W) x + m b'``.
    """

    def __init__(self, conv: nn.Conv2d) -> None:
        super().__init__()
        assert conv.bias is not None and conv.kernel_size == (1, 1), "a 1x1 convolution with bias"
        self.add = Implicit(conv.in_channels, "add")
        self.conv = conv
        self.mul = Implicit(conv.out_channels, "mul")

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
