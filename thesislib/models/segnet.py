"""SegNet (Badrinarayanan, Kendall, Cipolla, TPAMI 2017), the thesis' other baseline
(§4.2.1, Tables 4.2, 5.11).

An encoder of conv-BN-ReLU stages with 2 × 2 max pooling, a mirrored decoder, no skip
connections. Classic SegNet (``segnet-classic``) upsamples with the pooling indices
(max-unpooling) and uses VGG-16's 13 convolutions (29.4 M parameters with 6 classes). The
default is the thesis' fair setting (§4.2.1): 16 outputs per convolution, 4 levels (stride 8), two convolutions
per stage, and "linear upsampling" (bilinear) in place of the learned upsampling.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from thesislib.models.registry import register
from thesislib.models.unet import check_image, conv_bn_relu

__all__ = ["CLASSIC", "SegNet", "SegNetConfig", "max_unpool", "segnet", "segnet_classic"]


def max_unpool(y: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``F.max_unpool2d(y, indices, 2)`` after a 2 × 2 stride-2 max pool: each window's maximum
    back at its place, zeros elsewhere. Written as a mask on the nearest ×2 upsampling because
    ``max_unpool2d`` has no deterministic kernel and ``utils.seed_everything`` (the engine's
    seeding) asks for one; values and gradients are the same."""
    h, w = y.shape[-2:]
    up = y.repeat_interleave(2, -2).repeat_interleave(2, -1)  # [B, C, 2h, 2w]
    where = indices.repeat_interleave(2, -2).repeat_interleave(2, -1)  # flat index of each window's max
    grid = torch.arange(4 * h * w, device=y.device).view(2 * h, 2 * w)  # flat index of each pixel
    return torch.where(where == grid, up, torch.zeros((), dtype=y.dtype, device=y.device))


@dataclass(frozen=True)
class SegNetConfig:
    """Attributes:
        num_classes, in_chans: Output classes and image channels.
        widths: Channels of each encoder stage (the number of levels is its length).
        convs: Convolutions per stage (encoder; the decoder mirrors them).
        upsample: ``"bilinear"`` (thesis) or ``"unpool"`` (max-unpooling, the paper's).
        pool_last: Pool after the last stage too (classic SegNet, stride 32); without,
            the stride is ``2 ** (levels - 1)`` (fair setting: 8).
    """

    num_classes: int = 6
    in_chans: int = 3
    widths: tuple[int, ...] = (16, 16, 16, 16)
    convs: tuple[int, ...] = (2, 2, 2, 2)
    upsample: str = "bilinear"
    pool_last: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(self.widths))
        object.__setattr__(self, "convs", tuple(self.convs))
        assert len(self.widths) == len(self.convs) >= 2, "one width and one conv count per stage"
        assert self.upsample in ("bilinear", "unpool"), f"upsample {self.upsample!r}"


class SegNet(nn.Module):
    """``forward(x [B, C, H, W]) -> logits [B, num_classes, H, W]``; H, W multiples of :attr:`stride`."""

    def __init__(self, config: SegNetConfig = SegNetConfig()) -> None:
        super().__init__()
        self.config = c = config
        n = len(c.widths)
        self.pools = n if c.pool_last else n - 1
        self.stride = 2 ** self.pools
        ins = (c.in_chans,) + c.widths[:-1]
        self.encoder = nn.ModuleList(
            nn.Sequential(*[conv_bn_relu(ins[i] if j == 0 else w, w) for j in range(k)])
            for i, (w, k) in enumerate(zip(c.widths, c.convs)))
        # the decoder stage i mirrors encoder stage i: widths[i] -> ... -> widths[i - 1]
        outs = (c.widths[0],) + c.widths[:-1]
        self.decoder = nn.ModuleList(
            nn.Sequential(*[conv_bn_relu(w, outs[i] if j == k - 1 else w) for j in range(k)])
            for i, (w, k) in enumerate(zip(c.widths, c.convs)))
        self.head = nn.Conv2d(c.widths[0], c.num_classes, 1)
        self.feature_info = [{"channels": w, "stride": 2 ** min(i + 1, self.pools)}
                             for i, w in enumerate(c.widths)]

    def _encode(self, x: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        check_image(x, self.config.in_chans, self.stride)
        features, indices = [], []
        for i, block in enumerate(self.encoder):
            x = block(x)
            if i < self.pools:
                x, index = F.max_pool2d(x, 2, return_indices=True)
                indices.append(index)
            features.append(x)
        return features, indices

    def forward_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Encoder stage outputs (after pooling), ``[B, C_i, H / s_i, W / s_i]``."""
        return self._encode(x)[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features, indices = self._encode(x)
        y = features[-1]
        for i in reversed(range(len(self.decoder))):
            if i < self.pools:
                y = (max_unpool(y, indices[i]) if self.config.upsample == "unpool"
                     else F.interpolate(y, scale_factor=2, mode="bilinear", align_corners=False))
            y = self.decoder[i](y)
        return self.head(y)


#: The paper's SegNet (Badrinarayanan et al. 2017): the VGG-16 encoder's widths and convolutions,
#: max-unpooling, pooled after the last stage (stride 32).
CLASSIC = SegNetConfig(widths=(64, 128, 256, 512, 512), convs=(2, 2, 3, 3, 3), upsample="unpool", pool_last=True)


@register("segnet", test_input=(3, 32, 32), tasks=("segmentation",))
def segnet(**overrides) -> SegNet:
    """SegNet in the thesis' fair setting (§4.2.1): four 16-wide stages, bilinear upsampling."""
    return SegNet(SegNetConfig(**overrides))


@register("segnet-classic", test_input=(3, 32, 32), tasks=("segmentation",))
def segnet_classic(**overrides) -> SegNet:
    """The paper's SegNet (:data:`CLASSIC`, 29,472,454 parameters with six classes)."""
    return SegNet(replace(CLASSIC, **overrides))
