"""Monocular depth networks of chapter 3: the thesis' Swin encoder + CNN decoder, and DenseDepth.

* ``swin-depth-*`` (thesis §3.1.2, Fig. 3.6): a Swin Transformer encoder (``swin.py``) and a
  CNN decoder of 2×2 stride-2 deconvolutions, each followed by a 3×3 convolution with ReLU,
  with 512 → 256 → 128 → 64 features, and a final 1×1 convolution. Where §3.1.2 is silent
  or we depart from it, the choice is ours and named here:

  - *Departure*: a ReLU also follows each deconvolution (``deconv_relu=True``, every
    registered name but the ``-no-deconv-relu`` ones). §3.1.2 lists ReLU only with the
    convolutional layers; without this one each deconvolution and the 3×3 convolution after
    it would compose into one linear map. ``swin-depth-*-no-deconv-relu``
    (``deconv_relu=False``) is the decoder as §3.1.2 writes it (same parameters).
  - *Choice*: the encoder size. §3.1.2 names no Swin size; ``swin-depth-t`` (Swin-T, the
    smallest of Liu et al.'s ImageNet sizes) is the one the book's full setting uses.
  - *Choice*: skip connections. §3.1.2 does not say whether the decoder takes the encoder's
    stages; its description is a plain stack, so ``skips=False`` is the default and
    ``swin-depth-*-skips`` (``skips=True``) concatenates the encoder features of stride 16,
    8 and 4 after the matching deconvolution.
* ``densedepth-*`` (Alhashim & Wonka 2018, "High Quality Monocular Depth Estimation via
  Transfer Learning", arXiv:1812.11941; the baseline of Table 4.6): a DenseNet encoder
  (torchvision's architecture, no weights) and a decoder of a 1×1 convolution on the
  deepest features, four bilinear ×2 up-sampling blocks that concatenate the encoder's
  ``relu0``/``pool0``/``transition1``/``transition2`` outputs and apply two 3×3
  convolutions with LeakyReLU(0.2), and a 3×3 convolution to one channel. ``densedepth-169``
  has 42,657,689 parameters (the reference reports about 42.6 M: DenseNet-169 without its
  classifier, 12,484,480, plus a 30,173,209-parameter decoder).

Both predict at half the input resolution, as DenseDepth does (four ×2 steps from stride
32). Output parameterisation, shared so the comparison differs only in the networks:
``depth = min_depth + (max_depth - min_depth) * sigmoid(z)`` metres, bounded like the
KITTI evaluation cap. Inputs are ImageNet-normalised RGB ``[B, 3, H, W]``, H and W
multiples of 32.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.models.densenet import DenseNet

from thesislib.models.registry import register
from thesislib.models.swin import SWIN_NANO, SWIN_T, SwinConfig, SwinTransformer

__all__ = ["DenseDepth", "DenseDepthConfig", "DenseDepthDecoder", "DenseNetEncoder", "SwinDepth",
           "SwinDepthConfig", "ThesisDecoder", "UpBlock", "bounded_depth"]


def bounded_depth(z: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Metres from logits: ``min_depth + (max_depth - min_depth) * sigmoid(z)``."""
    return min_depth + (max_depth - min_depth) * torch.sigmoid(z)


class ThesisDecoder(nn.Module):
    """The thesis' CNN decoder (§3.1.2): per width c, ConvTranspose 2×2/2 → [ReLU] → Conv 3×3 → ReLU.

    The ReLU in brackets is not in §3.1.2 (``deconv_relu``, on by default: module docstring).
    Ends with the 1×1 convolution to one channel.

    Args:
        encoder_channels: channels of the encoder levels, shallow to deep (stride 4..32).
        channels: decoder widths, one ×2 step each (thesis: 512, 256, 128, 64).
        skips: concatenate the encoder level of matching stride after each deconvolution.
        deconv_relu: a ReLU after each deconvolution (our departure); False: §3.1.2 as written.
    """

    def __init__(self, encoder_channels: list[int], channels: tuple[int, ...] = (512, 256, 128, 64),
                 skips: bool = False, deconv_relu: bool = True):
        super().__init__()
        self.skips, self.deconv_relu = skips, deconv_relu
        # encoder levels at the strides the decoder passes through: 16, 8, 4 (none at 2)
        skip_channels = list(reversed(encoder_channels[:-1])) + [0] * len(channels)
        self.ups, self.convs = nn.ModuleList(), nn.ModuleList()
        previous = encoder_channels[-1]
        for i, width in enumerate(channels):
            extra = skip_channels[i] if skips else 0
            self.ups.append(nn.ConvTranspose2d(previous, width, kernel_size=2, stride=2))
            self.convs.append(nn.Conv2d(width + extra, width, kernel_size=3, padding=1))
            previous = width
        self.head = nn.Conv2d(previous, 1, kernel_size=1)

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        """features: encoder levels ``[B, C_i, H/s_i, W/s_i]``, shallow to deep → logits
        ``[B, 1, H/2^(5-n), ...]`` (stride 2 for n = 4 steps from stride 32)."""
        x, skips = features[-1], list(reversed(features[:-1]))
        for i, (up, conv) in enumerate(zip(self.ups, self.convs)):
            x = up(x)  # B, c_i, 2h, 2w
            if self.deconv_relu:
                x = F.relu(x)
            if self.skips and i < len(skips):
                x = torch.cat([x, skips[i]], dim=1)  # B, c_i + C_skip, 2h, 2w
            x = F.relu(conv(x))
        return self.head(x)  # B, 1, H/2, W/2


@dataclass(frozen=True)
class SwinDepthConfig:
    """The thesis' depth network (§3.1.2); defaults are ``swin-depth-t`` at the thesis' widths
    (Swin-T: our choice, §3.1.2 names no size)."""

    encoder: SwinConfig = replace(SWIN_T, num_classes=0)  # a backbone: no classifier head
    decoder_channels: tuple[int, ...] = (512, 256, 128, 64)
    skips: bool = False  # the thesis describes a plain deconvolution stack
    deconv_relu: bool = True  # our departure from §3.1.2 (module docstring); False: as written
    min_depth: float = 1e-3  # metres; the output range matches the KITTI evaluation cap
    max_depth: float = 80.0

    def __post_init__(self) -> None:
        # a checkpoint stores asdict(config): the encoder comes back as a dict
        if isinstance(self.encoder, dict):
            object.__setattr__(self, "encoder", SwinConfig(**self.encoder))
        object.__setattr__(self, "decoder_channels", tuple(self.decoder_channels))


class SwinDepth(nn.Module):
    """Swin encoder + the thesis' CNN decoder: ``[B, 3, H, W]`` → depth ``[B, 1, H/2, W/2]`` metres."""

    def __init__(self, config: SwinDepthConfig = SwinDepthConfig()):
        super().__init__()
        self.config = cfg = config
        assert cfg.encoder.num_classes == 0, "the depth encoder takes no classifier head"
        assert len(cfg.decoder_channels) == 4, "four ×2 steps bring stride 32 to stride 2"
        self.encoder = SwinTransformer(cfg.encoder)
        self.decoder = ThesisDecoder([f["channels"] for f in self.encoder.feature_info],
                                     cfg.decoder_channels, cfg.skips, cfg.deconv_relu)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        assert x.shape[-2] % 32 == 0 and x.shape[-1] % 32 == 0, "H and W must be multiples of 32"
        logits = self.decoder(self.encoder.forward_features(x))  # B, 1, H/2, W/2
        return bounded_depth(logits, self.config.min_depth, self.config.max_depth)


class DenseNetEncoder(nn.Module):
    """torchvision's DenseNet feature extractor with the five levels DenseDepth taps.

    ``forward_features`` returns ``relu0`` (stride 2), ``pool0`` (4), ``transition1`` (8),
    ``transition2`` (16) and ``relu(norm5)`` (32), as listed in ``feature_info``.
    """

    TAPS = ("relu0", "pool0", "transition1", "transition2", "norm5")

    def __init__(self, growth_rate: int = 32, block_config: tuple[int, ...] = (6, 12, 32, 32),
                 num_init_features: int = 64):
        super().__init__()
        self.features = DenseNet(growth_rate, block_config, num_init_features).features
        channels, c = [num_init_features, num_init_features], num_init_features
        for i, layers in enumerate(block_config):
            c += layers * growth_rate
            if i < len(block_config) - 1:
                c //= 2  # a transition halves the channels
                channels.append(c)
        channels = channels[:4] + [c]
        self.feature_info = [dict(channels=ch, stride=s) for ch, s in zip(channels, (2, 4, 8, 16, 32))]

    def forward_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        taps = []
        for name, module in self.features.named_children():
            x = module(x)
            if name in self.TAPS:
                taps.append(F.relu(x) if name == "norm5" else x)
        return taps


class UpBlock(nn.Module):
    """DenseDepth's up-sampling block: bilinear ×2 to the skip's size, concatenate, two 3×3
    convolutions each followed by LeakyReLU(0.2)."""

    def __init__(self, in_chans: int, out_chans: int):
        super().__init__()
        self.conv_a = nn.Conv2d(in_chans, out_chans, 3, padding=1)
        self.conv_b = nn.Conv2d(out_chans, out_chans, 3, padding=1)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=True)
        x = torch.cat([x, skip], dim=1)  # B, C + C_skip, h, w
        return F.leaky_relu(self.conv_b(F.leaky_relu(self.conv_a(x), 0.2)), 0.2)


class DenseDepthDecoder(nn.Module):
    """DenseDepth's decoder: 1×1 conv to ``width`` features, four :class:`UpBlock` halving the
    width, 3×3 conv to one channel (at the stride-2 level)."""

    def __init__(self, encoder_channels: list[int], decoder_width: float = 1.0):
        super().__init__()
        width = int(encoder_channels[-1] * decoder_width)
        self.conv = nn.Conv2d(encoder_channels[-1], width, 1)
        skips = list(reversed(encoder_channels[:-1]))  # stride 16, 8, 4, 2
        self.ups = nn.ModuleList(UpBlock(width // 2 ** i + skips[i], width // 2 ** (i + 1))
                                 for i in range(4))
        self.head = nn.Conv2d(width // 16, 1, 3, padding=1)

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        x = self.conv(features[-1])
        for up, skip in zip(self.ups, reversed(features[:-1])):
            x = up(x, skip)
        return self.head(x)  # B, 1, H/2, W/2


@dataclass(frozen=True)
class DenseDepthConfig:
    """DenseDepth (Alhashim & Wonka 2018); defaults are ``densedepth-169``."""

    growth_rate: int = 32
    block_config: tuple[int, ...] = (6, 12, 32, 32)  # DenseNet-169
    num_init_features: int = 64
    decoder_width: float = 1.0  # the PyTorch release's 1664 decoder features
    min_depth: float = 1e-3
    max_depth: float = 80.0


class DenseDepth(nn.Module):
    """DenseNet encoder + DenseDepth decoder: ``[B, 3, H, W]`` → depth ``[B, 1, H/2, W/2]`` metres."""

    def __init__(self, config: DenseDepthConfig = DenseDepthConfig()):
        super().__init__()
        self.config = cfg = config
        self.encoder = DenseNetEncoder(cfg.growth_rate, cfg.block_config, cfg.num_init_features)
        self.decoder = DenseDepthDecoder([f["channels"] for f in self.encoder.feature_info],
                                         cfg.decoder_width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        assert x.shape[-2] % 32 == 0 and x.shape[-1] % 32 == 0, "H and W must be multiples of 32"
        logits = self.decoder(self.encoder.forward_features(x))  # B, 1, H/2, W/2
        return bounded_depth(logits, self.config.min_depth, self.config.max_depth)


#: The Swin encoder sizes: Swin-T (our choice for the full setting: §3.1.2 names no size) and
#: a CPU-sized nano (embed 24, depths 1-1-2-1) with a 128-64-32-16 decoder.
SWIN_DEPTH_SIZES = {"t": SwinDepthConfig(),
                    "n": SwinDepthConfig(encoder=replace(SWIN_NANO, num_classes=0), decoder_channels=(128, 64, 32, 16))}
#: The decoder choices of the module docstring, one name suffix each: ``-skips`` takes the
#: encoder's stride-16/8/4 features; ``-no-deconv-relu`` is the decoder as §3.1.2 writes it.
DECODER_VARIANTS = {"": {}, "-skips": dict(skips=True), "-no-deconv-relu": dict(deconv_relu=False),
                    "-skips-no-deconv-relu": dict(skips=True, deconv_relu=False)}


def _swin_depth(base: SwinDepthConfig):
    def build(**overrides) -> SwinDepth:
        return SwinDepth(replace(base, **overrides))

    return build


for _size, _base in SWIN_DEPTH_SIZES.items():
    for _suffix, _options in DECODER_VARIANTS.items():
        register(f"swin-depth-{_size}{_suffix}", test_input=(3, 64, 64), tasks=("depth",))(
            _swin_depth(replace(_base, **_options)))


@register("densedepth-169", test_input=(3, 64, 64), tasks=("depth",))
def densedepth_169(**overrides) -> DenseDepth:
    """DenseDepth with DenseNet-169 (42,657,689 parameters; the reference: about 42.6 M)."""
    return DenseDepth(replace(DenseDepthConfig(), **overrides))


@register("densedepth-n", test_input=(3, 64, 64), tasks=("depth",))
def densedepth_n(**overrides) -> DenseDepth:
    """CPU-sized: DenseNet growth 12, blocks 2-4-8-6, 32 stem features, decoder width 0.5."""
    cfg = DenseDepthConfig(growth_rate=12, block_config=(2, 4, 8, 6), num_init_features=32,
                           decoder_width=0.5)
    return DenseDepth(replace(cfg, **overrides))
