"""U-Net (Ronneberger, Fischer, Brox, MICCAI 2015), as the thesis' baseline (§4.2.1, Table 4.2).

The thesis' fair comparison with its capsule network: "linear upsampling instead of
deconvolution", "the number of intermediate convolution outputs [reduced] to 16 and the
number of levels to 4", and about the capsule network's number of parameters, trained
with pixel-wise softmax cross-entropy (§4.2.1). That is the default config: every
convolution has 16 outputs (``channel_mult=1``), 4 resolution levels (stride 8), bilinear
upsampling. ``unet-classic`` is the paper's network: 64 channels doubling over 5
levels, 2 × 2 transposed convolutions (31.0 M parameters with 6 classes; the paper's
unpadded convolutions are padded here so that the output has the input's size).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from thesislib.models.registry import register

__all__ = ["CLASSIC", "UNet", "UNetConfig", "check_image", "conv_bn_relu", "unet", "unet_classic"]


def conv_bn_relu(in_chans: int, out_chans: int) -> nn.Sequential:
    """3 × 3 convolution (padded), batch norm, ReLU: the unit of U-Net and SegNet."""
    return nn.Sequential(nn.Conv2d(in_chans, out_chans, 3, padding=1, bias=False),
                         nn.BatchNorm2d(out_chans), nn.ReLU(inplace=True))


def check_image(x: torch.Tensor, in_chans: int, stride: int) -> None:
    """The entry check of the segmentation models: ``[B, in_chans, H, W]``, H and W
    multiples of ``stride``, finite values; a ``ValueError`` naming the problem otherwise."""
    if x.ndim != 4 or x.shape[1] != in_chans:
        raise ValueError(f"expected [B, {in_chans}, H, W], got {list(x.shape)}")
    if x.shape[-2] % stride or x.shape[-1] % stride:
        raise ValueError(f"H, W = {tuple(x.shape[-2:])} must be multiples of the stride {stride}")
    if not torch.isfinite(x).all():
        raise ValueError("input holds NaN or inf")


@dataclass(frozen=True)
class UNetConfig:
    """Attributes:
        num_classes, in_chans: Output classes and image channels.
        base_channels: Channels of the first level (16 in the thesis' setting, 64 classic).
        channel_mult: Channel factor per level (1: all convolutions 16 wide; 2: classic).
        levels: Resolution levels; the stride is ``2 ** (levels - 1)``.
        upsample: ``"bilinear"`` (the thesis' "linear upsampling") or ``"transposed"``.
    """

    num_classes: int = 6
    in_chans: int = 3
    base_channels: int = 16
    channel_mult: int = 1
    levels: int = 4
    upsample: str = "bilinear"

    def __post_init__(self) -> None:
        assert self.levels >= 2, "at least two levels"
        assert self.upsample in ("bilinear", "transposed"), f"upsample {self.upsample!r}"


class UNet(nn.Module):
    """``forward(x [B, C, H, W]) -> logits [B, num_classes, H, W]``; H, W multiples of
    :attr:`stride`. ``forward_features`` returns the encoder levels (``feature_info``)."""

    def __init__(self, config: UNetConfig = UNetConfig()) -> None:
        super().__init__()
        self.config = c = config
        widths = [c.base_channels * c.channel_mult ** i for i in range(c.levels)]
        self.stride = 2 ** (c.levels - 1)
        self.encoder = nn.ModuleList(
            nn.Sequential(conv_bn_relu(c.in_chans if i == 0 else widths[i - 1], w), conv_bn_relu(w, w))
            for i, w in enumerate(widths))
        # transposed: the paper halves the channels while upsampling; bilinear keeps them
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(widths[i + 1], widths[i], 2, stride=2) if c.upsample == "transposed"
            else nn.Identity() for i in range(c.levels - 1))
        up_channels = [widths[i] if c.upsample == "transposed" else widths[i + 1] for i in range(c.levels - 1)]
        self.decoder = nn.ModuleList(
            nn.Sequential(conv_bn_relu(up_channels[i] + widths[i], widths[i]), conv_bn_relu(widths[i], widths[i]))
            for i in range(c.levels - 1))
        self.head = nn.Conv2d(widths[0], c.num_classes, 1)
        self.feature_info = [{"channels": w, "stride": 2 ** i} for i, w in enumerate(widths)]

    def forward_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Encoder outputs at strides 1, 2, 4, ..., ``[B, C_i, H / 2^i, W / 2^i]``."""
        check_image(x, self.config.in_chans, self.stride)
        features = []
        for i, block in enumerate(self.encoder):
            x = block(F.max_pool2d(x, 2) if i else x)
            features.append(x)
        return features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = self.forward_features(x)
        y = features[-1]
        for i in reversed(range(self.config.levels - 1)):
            y = self.up[i](y)
            if self.config.upsample == "bilinear":
                y = F.interpolate(y, scale_factor=2, mode="bilinear", align_corners=False)
            y = self.decoder[i](torch.cat([y, features[i]], 1))  # [B, C_up + C_i, H / 2^i, W / 2^i] in
        return self.head(y)


#: The paper's U-Net (Ronneberger et al. 2015): 64 channels doubling over 5 levels, transposed
#: convolutions halving the channels on the way up.
CLASSIC = UNetConfig(base_channels=64, channel_mult=2, levels=5, upsample="transposed")


@register("unet", test_input=(3, 32, 32), tasks=("segmentation",))
def unet(**overrides) -> UNet:
    """U-Net in the thesis' fair setting (§4.2.1): 16 channels at all four levels, bilinear upsampling."""
    return UNet(UNetConfig(**overrides))


@register("unet-classic", test_input=(3, 32, 32), tasks=("segmentation",))
def unet_classic(**overrides) -> UNet:
    """The paper's U-Net (:data:`CLASSIC`, 31,037,958 parameters with six classes)."""
    return UNet(replace(CLASSIC, **overrides))
