"""YOLOv7, -tiny and -X, the thesis' attention and Swin variants, with the distance output (§3.1.4).

YOLOv7 by C.-Y. Wang, A. Bochkovskiy and H.-Y. M. Liao (2022; WongKinYiu/yolov7, GPL-3.0,
``cfg/training/yolov7{,-tiny,x}.yaml``, ``models/common.py``, ``models/yolo.py``); this is
a re-implementation of the released training architectures in Python, not a copy. The
blocks (ELAN, MP transition, SPPCSPC, RepConv, the implicit layers) live in
``thesislib/models/yolov7_blocks.py``, the head it shares with YOLOv5 in ``yolo_head.py``.
Each model: a stem, an ELAN at stride 4, then three (downsample, ELAN) stages giving P3/8,
P4/16, P5/32; SPPCSPC on P5; a PANet neck of ELANs; one 3x3 convolution per level
(RepConv in yolov7); and ``IDetect``, the shared ``Detect`` whose 1x1 convolutions are
wrapped in YOLOR's implicit layers (:class:`ImplicitDetect`).
:meth:`YOLOv7.fuse` gives the deploy form: every BN, RepConv and implicit layer folded
into plain convolutions (Table 5.4's 36.9 M / 104.7 G, 6.2 M / 13.8 G and 71.3 M / 189.9 G
are the deploy forms at 640).

* ``yolov7``: SiLU, RepConv head, MP transitions.
* ``yolov7x``: wider (stem 40), longer ELANs (six 3x3 convolutions), plain 3x3 head.
* ``yolov7-tiny``: LeakyReLU(0.1), two-convolution ELANs, max-pool downsampling in the
  backbone and strided 3x3 convolutions in the neck, a light SPP block, plain 3x3 head; its
  anchors are YOLOv5's, as in the released cfg (a later upstream commit re-fitted them).

The thesis' changes (§3.1.4, Fig. 3.9, Tables 5.5–5.6), each one config field:

* ``attn="cbam" | "sk" | "gam"``: one attention block on each of the three neck outputs
  (P3, P4, P5), just before the head's 3x3 convolutions. The thesis says only that CBAM
  "enhances the feature extraction process, thereby avoiding alterations to the original
  feature extraction"; re-weighting the features the head reads leaves every backbone and
  neck layer as released, and keeps SK (two full 3x3 convolutions per block) affordable.
* ``transformer=True`` (``-tr``): "we remove the last ELAN in the YOLOv7 backbone and some
  ELANs in the neck and instead integrate the Swin Transformer encoder". Here: the last
  backbone ELAN (P5, after the last MP) and the two bottom-up neck ELANs that produce the
  P4 and P5 outputs become ``yolo_head.C3STR`` blocks (a CSP block around a W-MSA/SW-MSA
  Swin stage, Eq. 3.25–3.28). The P3 path keeps its ELANs: windows at stride 8 are the
  costliest, and small, distant vehicles need local detail most.
* ``distance=True``: the extended prediction vector of Fig. 3.10 (``yolo_head.Detect``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from itertools import product

import torch
import torch.nn as nn

from thesislib.models.attention import get_attn
from thesislib.models.common import ConvBNAct, make_divisible
from thesislib.models.registry import register
from thesislib.models.yolo_head import C3STR, STRIDES, YOLOV5_ANCHORS, Detect, YOLODetector
from thesislib.models.yolov7_blocks import ELAN, SPPCSPC, ImplicitConv, MPTransition, RepConv

__all__ = ["ANCHORS", "ImplicitDetect", "YOLOv7", "YOLOv7Config", "YOLOV7", "YOLOV7_TINY", "YOLOV7X"]

#: YOLOv7's anchors (w, h) in pixels at a 640 input, for P3/8, P4/16 and P5/32.
ANCHORS = (((12, 16), (19, 36), (40, 28)),
           ((36, 75), (76, 55), (72, 146)),
           ((142, 110), (192, 243), (459, 401)))


class ImplicitDetect(Detect):
    """YOLOv7's ``IDetect``: :class:`yolo_head.Detect` (same outputs, bias priors and distance
    extension) with each level's 1x1 convolution wrapped as ``ImplicitM(conv(ImplicitA(x)))``
    (``yolov7_blocks.ImplicitConv``)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.convs = nn.ModuleList(ImplicitConv(conv) for conv in self.convs)


@dataclass(frozen=True)
class YOLOv7Config:
    """A YOLOv7 architecture as released, plus the thesis' options; defaults are ``yolov7``.

    Channel numbers are those of the reference cfgs at width 1 (``width`` scales them all,
    rounded up to multiples of 8).

    Attributes:
        stem: ``(out_chans, stride)`` of each 3x3 stem convolution.
        backbone: ``(out_chans, hidden)`` of the four backbone ELANs (strides 4, 8, 16, 32).
        backbone_depth, backbone_step: their 3x3 chain length and concatenation step.
        spp: output channels of SPPCSPC.
        lateral: channels of the top-down 1x1 laterals at P4 and P3.
        neck: ``(out_chans, hidden, chain_chans)`` of the four neck ELANs: top-down P4, P3
            (the P3 output), bottom-up P4, P5 (the P4 and P5 outputs).
        neck_depth, neck_step: their chain length and step.
        head: channels of the 3x3 convolution before Detect at P3, P4, P5.
        rep_head: those convolutions are RepConvs (yolov7) or plain (tiny, x).
        mp_transitions: MP transitions downsample (yolov7, x); ``False`` is tiny's max-pool
            in the backbone and 3x3 stride-2 convolutions in the neck.
        light_spp: tiny's SPPCSPC without its three inner convolutions.
        leaky: LeakyReLU(0.1) instead of SiLU (tiny).
        width: channel multiple (e.g. 0.5 for a CPU-sized model).
        attn: ``None``, ``"cbam"``, ``"sk"``, ``"gam"`` (any name of ``get_attn``) on the
            three neck outputs.
        transformer: Swin stages (``C3STR``) replace the last backbone ELAN and the P4, P5
            output ELANs of the neck.
        window_size: of the Swin attention.
        distance, distance_per_class, max_distance: the distance output (``yolo_head.Detect``).
    """

    stem: tuple = ((32, 1), (64, 2), (64, 1), (128, 2))
    backbone: tuple = ((256, 64), (512, 128), (1024, 256), (1024, 256))
    backbone_depth: int = 4
    backbone_step: int = 2
    spp: int = 512
    lateral: tuple = (256, 128)
    neck: tuple = ((256, 256, 128), (128, 128, 64), (256, 256, 128), (512, 512, 256))
    neck_depth: int = 4
    neck_step: int = 1
    head: tuple = (256, 512, 1024)
    rep_head: bool = True
    mp_transitions: bool = True
    light_spp: bool = False
    leaky: bool = False
    width: float = 1.0
    num_classes: int = 80
    in_chans: int = 3
    anchors: tuple = ANCHORS
    attn: str | None = None
    transformer: bool = False
    window_size: int = 8
    distance: bool = False
    distance_per_class: bool = False
    max_distance: float = 100.0

    def __post_init__(self) -> None:
        assert len(self.backbone) == 4 and len(self.neck) == 4 and len(self.head) == 3, \
            "four backbone ELANs, four neck ELANs, three detection levels"
        assert self.num_classes >= 1, "num_classes must be >= 1"
        assert self.width > 0, "width must be positive"


class YOLOv7(YOLODetector):
    """YOLOv7 (§3.1.4): stem, ELAN backbone, SPPCSPC, ELAN PANet neck, IDetect.

    ``forward(x)`` takes ``[B, 3, H, W]`` with H and W multiples of 32 and returns the raw
    head outputs, a list over P3, P4, P5 of ``[B, A, H/s, W/s, 5 + C + D]`` logits, the
    interface of ``YOLOv5`` (``losses.yolo.YOLOLoss.for_model``, ``tasks.detection``).
    """

    def __init__(self, config: YOLOv7Config = YOLOv7Config()) -> None:
        super().__init__()
        self.config = cfg = config
        ch = lambda c: make_divisible(c * cfg.width, 8)  # noqa: E731
        act = partial(nn.LeakyReLU, 0.1) if cfg.leaky else nn.SiLU

        def conv(c1: int, c2: int, k: int = 1, s: int = 1) -> ConvBNAct:
            return ConvBNAct(c1, c2, k, s, act=act())

        def elan(c1: int, spec: tuple, depth: int, step: int, swin: bool = False) -> nn.Module:
            """An ELAN from ``(out, hidden[, chain])`` at width 1, or a Swin CSP block in its place."""
            out, hidden, chain = (*spec, spec[-1]) if len(spec) == 2 else spec
            if swin:
                return C3STR(c1, ch(out), 1, cfg.window_size)
            return ELAN(c1, ch(out), ch(hidden), ch(chain), depth, step, act)

        def neck_down(c: int) -> nn.Module:  # [B, c, H, W] -> [B, 2c, H/2, W/2]
            return MPTransition(c, c, act) if cfg.mp_transitions else conv(c, 2 * c, 3, 2)

        # Backbone: the stem, an ELAN at stride 4, then (downsample, ELAN) to P3, P4, P5.
        stem, c = [], cfg.in_chans
        for out, stride in cfg.stem:
            stem.append(conv(c, ch(out), 3, stride))
            c = ch(out)
        self.stem = nn.Sequential(*stem)
        self.stage1 = elan(c, cfg.backbone[0], cfg.backbone_depth, cfg.backbone_step)
        stages, c = [], ch(cfg.backbone[0][0])
        for i, spec in enumerate(cfg.backbone[1:], start=1):
            down = MPTransition(c, c // 2, act) if cfg.mp_transitions else nn.MaxPool2d(2, 2)
            swin = cfg.transformer and i == len(cfg.backbone) - 1  # the last backbone ELAN
            stages.append(nn.Sequential(down, elan(c, spec, cfg.backbone_depth, cfg.backbone_step, swin)))
            c = ch(spec[0])
        self.stage2, self.stage3, self.stage4 = stages
        c3, c4, c5 = (ch(out) for out, _ in cfg.backbone[1:])
        # Neck: SPPCSPC, top-down (FPN) to P3, then bottom-up (PAN) to P4 and P5.
        depth, step = cfg.neck_depth, cfg.neck_step
        top4, out3, out4, out5 = cfg.neck
        spp, lat4, lat3 = ch(cfg.spp), ch(cfg.lateral[0]), ch(cfg.lateral[1])
        n4, n3, m4, m5 = (ch(spec[0]) for spec in cfg.neck)
        self.spp = SPPCSPC(c5, spp, light=cfg.light_spp, act=act)
        self.lateral5, self.lateral_p4 = conv(spp, lat4), conv(c4, lat4)
        self.upsample = nn.Upsample(scale_factor=2, mode="nearest")
        self.top_down4 = elan(2 * lat4, top4, depth, step)
        self.lateral4, self.lateral_p3 = conv(n4, lat3), conv(c3, lat3)
        self.out3 = elan(2 * lat3, out3, depth, step)
        self.down3 = neck_down(n3)
        self.out4 = elan(2 * n3 + n4, out4, depth, step, cfg.transformer)
        self.down4 = neck_down(m4)
        self.out5 = elan(2 * m4 + spp, out5, depth, step, cfg.transformer)
        # Head: attention (the thesis' variants), one 3x3 convolution per level, IDetect.
        self.attn = nn.ModuleList(get_attn(cfg.attn, c) for c in (n3, m4, m5))
        channels = tuple(ch(c) for c in cfg.head)
        head = ((lambda c1, c2: RepConv(c1, c2, 3, act=act())) if cfg.rep_head  # noqa: E731
                else (lambda c1, c2: conv(c1, c2, 3)))
        self.head = nn.ModuleList(head(c1, c2) for c1, c2 in zip((n3, m4, m5), channels))
        self.detect = ImplicitDetect(cfg.num_classes, channels, cfg.anchors, STRIDES,
                                     cfg.distance, cfg.distance_per_class, cfg.max_distance)
        self.feature_info = [dict(channels=c, stride=s, module=f"head.{i}")
                             for i, (c, s) in enumerate(zip(channels, STRIDES))]

    def forward_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The three maps P3, P4, P5 ``[B, C_l, H/s_l, W/s_l]`` that the detection head reads."""
        if x.ndim != 4 or x.shape[2] % 32 or x.shape[3] % 32:
            raise ValueError(f"YOLOv7 needs [B, C, H, W] with H, W multiples of 32, got {tuple(x.shape)}"
                             " (pad or resize the image, e.g. data.detection.letterbox)")
        p3 = self.stage2(self.stage1(self.stem(x)))  # [B, c3, H/8, W/8]
        p4 = self.stage3(p3)  # [B, c4, H/16, W/16]
        spp = self.spp(self.stage4(p4))  # [B, spp, H/32, W/32]
        lat5 = self.lateral5(spp)
        t4 = torch.cat([self.lateral_p4(p4), self.upsample(lat5)], 1)  # [B, 2 lat4, H/16, W/16]
        t4 = self.top_down4(t4)  # [B, n4, H/16, W/16]
        lat4 = self.lateral4(t4)
        out3 = torch.cat([self.lateral_p3(p3), self.upsample(lat4)], 1)  # [B, 2 lat3, H/8, W/8]
        out3 = self.out3(out3)  # [B, n3, H/8, W/8]
        out4 = self.out4(torch.cat([self.down3(out3), t4], 1))  # cat [B, 2 n3 + n4, H/16, W/16]
        out5 = self.out5(torch.cat([self.down4(out4), spp], 1))  # cat [B, 2 m4 + spp, H/32, W/32]
        return [head(attn(y)) for y, attn, head in zip((out3, out4, out5), self.attn, self.head)]

    def fuse(self) -> "YOLOv7":
        """The deploy form, in place, for inference: every ConvBNAct's BN folded into its
        convolution, every RepConv into one 3x3 convolution, the implicit layers into the
        detection convolutions (the BNs inside the SK and GAM attention blocks stay; the
        released models have none). Outputs in eval mode are unchanged."""
        for module in list(self.modules()):
            if isinstance(module, (ConvBNAct, RepConv, ImplicitConv)):
                module.fuse()
        return self



# --- the released architectures and the registered variants ------------------------------

YOLOV7 = YOLOv7Config()
YOLOV7X = replace(YOLOV7, stem=((40, 1), (80, 2), (80, 1), (160, 2)),
                  backbone=((320, 64), (640, 128), (1280, 256), (1280, 256)), backbone_depth=6,
                  spp=640, lateral=(320, 160),
                  neck=((320, 256, 256), (160, 128, 128), (320, 256, 256), (640, 512, 512)),
                  neck_depth=6, neck_step=2, head=(320, 640, 1280), rep_head=False)
YOLOV7_TINY = replace(YOLOV7, stem=((32, 2), (64, 2)),
                      backbone=((64, 32), (128, 64), (256, 128), (512, 256)), backbone_depth=2,
                      backbone_step=1, spp=256, lateral=(128, 64),
                      neck=((128, 64, 64), (64, 32, 32), (128, 64, 64), (256, 128, 128)), neck_depth=2,
                      head=(128, 256, 512), rep_head=False, mp_transitions=False, light_spp=True,
                      leaky=True, anchors=YOLOV5_ANCHORS)

#: The thesis' attention variants (Table 5.5); ``-tr`` adds the Swin stages (Fig. 3.9).
ATTENTION_VARIANTS = {"": None, "-cbam": "cbam", "-sk": "sk", "-gam": "gam"}


def _variant(base: YOLOv7Config, attn: str | None, transformer: bool):
    def build(**overrides) -> YOLOv7:
        return YOLOv7(replace(base, **{"attn": attn, "transformer": transformer, **overrides}))

    return build


@register("yolov7x", test_input=(3, 64, 64), tasks=("distance",))
def yolov7x(**overrides) -> YOLOv7:
    """YOLOv7-X as released: 71,347,394 parameters, 71,311,741 fused (80 classes)."""
    return YOLOv7(replace(YOLOV7X, **overrides))


for (_name, _base), (_suffix, _attn), _tr in product((("yolov7", YOLOV7), ("yolov7-tiny", YOLOV7_TINY)),
                                                    ATTENTION_VARIANTS.items(), (False, True)):
    register(f"{_name}{_suffix}{'-tr' if _tr else ''}", test_input=(3, 64, 64), tasks=("distance",))(
        _variant(_base, _attn, _tr))
