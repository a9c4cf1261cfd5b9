"""Swin Transformer: shifted-window self-attention, the library's one window attention.

Liu et al. 2021, "Swin Transformer: Hierarchical Vision Transformer using Shifted Windows"
(arXiv:2103.14030). The thesis uses it as the depth encoder (§3.1.2, Fig. 3.6; §3.1.2 names
no size, so Swin-T in ``swin-depth-t`` is our choice) and inside its detectors (§3.1.3: W-MSA and SW-MSA blocks, Eq. 3.25–3.28; YOLOv5/YOLOv7 ``-tr`` heads;
the Swin baseline of Table 4.9). Layout and parameter names follow Microsoft's reference and timm's
``swin_transformer.py`` (both MIT licence), channels last inside the blocks as timm ≥ 0.9,
so timm's weights map one to one (``swin_convert.py``): ``swin-t`` has 28,288,354
parameters with the 1000-class head, as timm's ``swin_tiny_patch4_window7_224``.

Unlike the reference, every size is handled on the fly rather than at construction: a
block pads its input to the window multiple, builds the shift mask for that padded size and
also masks the padding (so padded zeros never enter a real token's attention), and shrinks
its window per dimension when the feature map is smaller (timm's rule). The relative
position bias table keeps its full-window size; a shrunk window reads its sub-table.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
import torch.nn as nn
import torch.nn.functional as F

from thesislib.models.registry import register

__all__ = [
    "DropPath", "Mlp", "PatchEmbed", "PatchMerging", "SwinConfig", "SwinStage",
    "SwinTransformer", "SwinTransformerBlock", "WindowAttention", "SWIN_T", "SWIN_S",
    "SWIN_B", "SWIN_MICRO", "SWIN_NANO", "relative_position_index", "shifted_window_mask",
    "window_partition", "window_reverse",
]

# -100 rather than -inf: the reference's value; a fully masked row stays finite.
MASK_VALUE = -100.0


def window_partition(x: torch.Tensor, window_size: int | tuple[int, int]) -> torch.Tensor:
    """Split ``[B, H, W, C]`` (H, W multiples of the window) into ``[B*nW, wh, ww, C]``."""
    wh, ww = (window_size, window_size) if isinstance(window_size, int) else window_size
    B, H, W, C = x.shape
    x = x.reshape(B, H // wh, wh, W // ww, ww, C)  # B, H/wh, wh, W/ww, ww, C
    return x.permute(0, 1, 3, 2, 4, 5).reshape(-1, wh, ww, C)  # B*nW, wh, ww, C


def window_reverse(windows: torch.Tensor, window_size: int | tuple[int, int], H: int, W: int
                   ) -> torch.Tensor:
    """Inverse of :func:`window_partition`: ``[B*nW, wh, ww, C]`` back to ``[B, H, W, C]``."""
    wh, ww = (window_size, window_size) if isinstance(window_size, int) else window_size
    C = windows.shape[-1]
    x = windows.reshape(-1, H // wh, W // ww, wh, ww, C)  # B, H/wh, W/ww, wh, ww, C
    return x.permute(0, 1, 3, 2, 4, 5).reshape(-1, H, W, C)  # B, H, W, C


def relative_position_index(wh: int, ww: int, table_size: int, device=None) -> torch.Tensor:
    """Index into a ``(2*table_size-1)**2`` bias table for every token pair of a wh×ww window.

    With ``wh == ww == table_size`` this is the reference's index; a smaller window reads the
    central part of the same table, since its offsets are a subset of the full window's.
    Returns ``[wh*ww, wh*ww]`` long.
    """
    coords = torch.stack(torch.meshgrid(torch.arange(wh, device=device),
                                        torch.arange(ww, device=device), indexing="ij"))  # 2, wh, ww
    coords = coords.flatten(1)  # 2, N
    rel = coords[:, :, None] - coords[:, None, :] + (table_size - 1)  # 2, N, N, offsets ≥ 0
    return rel[0] * (2 * table_size - 1) + rel[1]  # N, N


def shifted_window_mask(Hp: int, Wp: int, H: int, W: int, window: tuple[int, int],
                        shift: tuple[int, int], device=None) -> torch.Tensor | None:
    """The additive attention mask of one (shifted) window partition, ``[nW, N, N]`` or None.

    Tokens may attend to each other only if they came from the same region before the cyclic
    shift (Liu et al. 2021, Fig. 4) and neither is padding. ``Hp, Wp`` is the padded size, ``H, W`` the valid
    one; padding sits at the bottom/right before the shift.
    """
    if not any(shift) and (Hp, Wp) == (H, W):
        return None
    # regions are labelled in the shifted frame, as the reference does
    region = torch.zeros(Hp, Wp, device=device)
    for i, hs in enumerate(_slices(Hp, window[0], shift[0])):
        for j, ws in enumerate(_slices(Wp, window[1], shift[1])):
            region[hs, ws] = 3 * i + j + 1
    valid = torch.zeros(Hp, Wp, dtype=torch.bool, device=device)
    valid[:H, :W] = True  # padding sits at the bottom/right before the shift
    valid = torch.roll(valid, shifts=(-shift[0], -shift[1]), dims=(0, 1))
    region = region.masked_fill(~valid, 0)  # region 0 (padding) is never attended
    windows = window_partition(region[None, :, :, None], window).flatten(1)  # nW, N
    same = (windows[:, :, None] == windows[:, None, :]) & (windows[:, None, :] > 0)  # nW, N, N
    return torch.zeros(same.shape, device=device).masked_fill(~same, MASK_VALUE)


def _slices(size: int, window: int, shift: int) -> list[slice]:
    """The reference's three regions along one axis: untouched, shifted-in, wrapped."""
    if shift == 0:
        return [slice(0, size)]
    return [slice(0, size - window), slice(size - window, size - shift), slice(size - shift, size)]


class DropPath(nn.Module):
    """Stochastic depth (Huang et al. 2016): drop a residual branch per sample in training."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(1 - self.p)
        return x * keep / (1 - self.p)


class Mlp(nn.Module):
    """The transformer's two-layer feed-forward network with GELU ("MLP" of Eq. 3.26)."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1, self.act, self.fc2 = nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class WindowAttention(nn.Module):
    """Multi-head self-attention inside windows with relative position bias (Liu et al. 2021, Eq. 4).

    ``Attention(Q, K, V) = SoftMax(Q K^T / sqrt(d) + B) V``, B read from a learned
    ``(2M-1)^2 × heads`` table by each token pair's offset (M = window size).

    Args:
        dim: channels C. window_size: M. num_heads: heads (C must divide by it).
    """

    def __init__(self, dim: int, window_size: int, num_heads: int, qkv_bias: bool = True,
                 attn_drop: float = 0.0, proj_drop: float = 0.0):
        super().__init__()
        assert dim % num_heads == 0, f"dim {dim} not divisible by num_heads {num_heads}"
        self.window_size, self.num_heads, self.attn_drop = window_size, num_heads, attn_drop
        self.relative_position_bias_table = nn.Parameter(
            torch.zeros((2 * window_size - 1) ** 2, num_heads))
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)
        self.qkv = nn.Linear(dim, 3 * dim, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.proj_drop = nn.Dropout(proj_drop)

    def position_bias(self, wh: int, ww: int) -> torch.Tensor:
        """The bias B for a wh×ww window: ``[heads, N, N]``."""
        index = relative_position_index(wh, ww, self.window_size, self.qkv.weight.device)
        return self.relative_position_bias_table[index].permute(2, 0, 1)  # heads, N, N

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None,
                window: tuple[int, int] | None = None) -> torch.Tensor:
        """Args: x ``[B*nW, N, C]``; mask ``[nW, N, N]`` additive (0 / -100) or None;
        window ``(wh, ww)`` with wh*ww = N (default M×M). Returns ``[B*nW, N, C]``."""
        Bw, N, C = x.shape
        wh, ww = window or (self.window_size, self.window_size)
        assert wh * ww == N, f"{N} tokens do not fill a {wh}x{ww} window"
        qkv = self.qkv(x).view(Bw, N, 3, self.num_heads, C // self.num_heads)  # B*nW, N, 3, h, d
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each B*nW, h, N, d
        bias = self.position_bias(wh, ww)  # h, N, N
        nW = 1 if mask is None else mask.shape[0]
        if mask is not None:
            bias = bias + mask[:, None]  # nW, h, N, N
        # windows are image-major (window_partition), so [B, nW] broadcasts the mask over B
        q, k, v = (t.reshape(Bw // nW, nW, *t.shape[1:]) for t in (q, k, v))  # B, nW, h, N, d
        x = F.scaled_dot_product_attention(q, k, v, attn_mask=bias,
                                           dropout_p=self.attn_drop if self.training else 0.0)
        x = x.reshape(Bw, self.num_heads, N, -1).transpose(1, 2).reshape(Bw, N, C)  # B*nW, N, C
        return self.proj_drop(self.proj(x))


class SwinTransformerBlock(nn.Module):
    """One Swin block (Eq. 3.25–3.26, or 3.27–3.28 shifted): (S)W-MSA and an MLP, each a
    pre-norm residual.

    Input and output ``[B, H, W, C]`` (channels last), any H and W.

    Args:
        shift_size: 0 for W-MSA, ``window_size // 2`` for SW-MSA.
    """

    def __init__(self, dim: int, num_heads: int, window_size: int = 7, shift_size: int = 0,
                 mlp_ratio: float = 4.0, qkv_bias: bool = True, drop_path: float = 0.0,
                 attn_drop: float = 0.0, proj_drop: float = 0.0):
        super().__init__()
        assert 0 <= shift_size < window_size, "shift_size must be in [0, window_size)"
        self.window_size, self.shift_size = window_size, shift_size
        self.norm1 = nn.LayerNorm(dim)
        self.attn = WindowAttention(dim, window_size, num_heads, qkv_bias, attn_drop, proj_drop)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.drop_path = DropPath(drop_path)

    def window_and_shift(self, H: int, W: int) -> tuple[tuple[int, int], tuple[int, int]]:
        """timm's rule per axis: a map no larger than the window is one window, unshifted."""
        window = tuple(min(s, self.window_size) for s in (H, W))
        shift = tuple(0 if s <= self.window_size else self.shift_size for s in (H, W))
        return window, shift

    def _attention(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, C = x.shape
        window, shift = self.window_and_shift(H, W)
        pad_h, pad_w = (-H) % window[0], (-W) % window[1]
        x = F.pad(x, (0, 0, 0, pad_w, 0, pad_h))  # B, Hp, Wp, C
        Hp, Wp = H + pad_h, W + pad_w
        if any(shift):
            x = torch.roll(x, shifts=(-shift[0], -shift[1]), dims=(1, 2))
        mask = shifted_window_mask(Hp, Wp, H, W, window, shift, x.device)
        windows = window_partition(x, window).reshape(-1, window[0] * window[1], C)  # B*nW, N, C
        windows = self.attn(windows, mask=mask, window=window)  # B*nW, N, C
        x = window_reverse(windows.view(-1, *window, C), window, Hp, Wp)  # B, Hp, Wp, C
        if any(shift):
            x = torch.roll(x, shifts=shift, dims=(1, 2))
        return x[:, :H, :W]  # B, H, W, C

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.drop_path(self._attention(self.norm1(x)))
        return x + self.drop_path(self.mlp(self.norm2(x)))


class SwinStage(nn.Module):
    """``depth`` Swin blocks alternating W-MSA and SW-MSA (shift ``window_size // 2``).

    A drop-in block for CNNs: input and output ``[B, C, H, W]`` (set ``channels_last`` for
    ``[B, H, W, C]``, as the Swin backbone uses it). ``drop_path`` is one rate or one per block.
    """

    def __init__(self, dim: int, depth: int, num_heads: int, window_size: int = 7,
                 mlp_ratio: float = 4.0, qkv_bias: bool = True,
                 drop_path: float | list[float] = 0.0, channels_last: bool = False):
        super().__init__()
        rates = drop_path if isinstance(drop_path, (list, tuple)) else [drop_path] * depth
        assert len(rates) == depth, f"{len(rates)} drop-path rates for {depth} blocks"
        self.channels_last = channels_last
        self.blocks = nn.Sequential(*[
            SwinTransformerBlock(dim, num_heads, window_size, 0 if i % 2 == 0 else window_size // 2,
                                 mlp_ratio, qkv_bias, rates[i]) for i in range(depth)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            return self.blocks(x)
        return self.blocks(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)  # B, C, H, W


class PatchEmbed(nn.Module):
    """Split the image into non-overlapping p×p patches and embed each ("patch partition" +
    "linear embedding" of Liu et al. 2021, Fig. 3): ``[B, 3, H, W]`` → ``[B, H/p, W/p, C]``, layer-normed."""

    def __init__(self, in_chans: int = 3, embed_dim: int = 96, patch_size: int = 4):
        super().__init__()
        self.proj = nn.Conv2d(in_chans, embed_dim, patch_size, stride=patch_size)
        self.norm = nn.LayerNorm(embed_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.proj(x).permute(0, 2, 3, 1))  # B, H/p, W/p, C


class PatchMerging(nn.Module):
    """Concatenate each 2×2 neighbourhood and project 4C → 2C ("patch merging", Liu et al. 2021):
    ``[B, H, W, C]`` → ``[B, ⌈H/2⌉, ⌈W/2⌉, 2C]``; odd sizes are zero-padded as in timm."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(4 * dim)
        self.reduction = nn.Linear(4 * dim, 2 * dim, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, C = x.shape
        x = F.pad(x, (0, 0, 0, W % 2, 0, H % 2))  # B, Hp, Wp, C
        Hp, Wp = x.shape[1:3]
        # timm's channel order (w-offset major), so its reduction weights apply unchanged
        x = x.view(B, Hp // 2, 2, Wp // 2, 2, C).permute(0, 1, 3, 4, 2, 5)  # B, H/2, W/2, 2, 2, C
        return self.reduction(self.norm(x.flatten(3)))  # B, H/2, W/2, 2C


@dataclass(frozen=True)
class SwinConfig:
    """Swin Transformer hyperparameters; defaults are Swin-T (Liu et al. 2021, Table 1)."""

    in_chans: int = 3
    num_classes: int = 1000  # ImageNet head of the reference; 0 = no head (a pure backbone)
    patch_size: int = 4
    embed_dim: int = 96
    depths: tuple[int, ...] = (2, 2, 6, 2)
    num_heads: tuple[int, ...] = (3, 6, 12, 24)
    window_size: int = 7
    mlp_ratio: float = 4.0
    qkv_bias: bool = True
    drop_path_rate: float = 0.1  # timm's default; the paper trains Swin-T with 0.2

    def __post_init__(self) -> None:
        object.__setattr__(self, "depths", tuple(self.depths))  # yaml gives a list
        object.__setattr__(self, "num_heads", tuple(self.num_heads))


SWIN_T = SwinConfig()
SWIN_S = SwinConfig(depths=(2, 2, 18, 2), drop_path_rate=0.3)
SWIN_B = SwinConfig(embed_dim=128, depths=(2, 2, 18, 2), num_heads=(4, 8, 16, 32), drop_path_rate=0.5)
# CPU-sized configs for the notebooks: same four-stage layout, narrower and shallower.
SWIN_MICRO = SwinConfig(embed_dim=48, depths=(2, 2, 2, 2), num_heads=(2, 4, 8, 16), drop_path_rate=0.0)
SWIN_NANO = SwinConfig(embed_dim=24, depths=(1, 1, 2, 1), num_heads=(1, 2, 4, 8), drop_path_rate=0.0)


class SwinTransformer(nn.Module):
    """The hierarchical Swin encoder (§3.1.2, the encoder of Fig. 3.6) with an optional head.

    ``forward_features`` returns the four stage outputs ``[B, C_i, H/s_i, W/s_i]`` with
    ``s_i`` = 4, 8, 16, 32 and ``C_i = embed_dim * 2**i`` (listed in ``feature_info``);
    ``forward`` returns logits ``[B, num_classes]`` (final LayerNorm, average pool, linear).
    """

    def __init__(self, config: SwinConfig = SWIN_T):
        super().__init__()
        self.config = cfg = config
        assert len(cfg.depths) == len(cfg.num_heads), "one head count per stage"
        dims = [cfg.embed_dim * 2 ** i for i in range(len(cfg.depths))]
        rates = torch.linspace(0, cfg.drop_path_rate, sum(cfg.depths)).tolist()  # per block, rising
        self.patch_embed = PatchEmbed(cfg.in_chans, cfg.embed_dim, cfg.patch_size)
        self.merges = nn.ModuleList(PatchMerging(d) for d in dims[:-1])
        self.stages = nn.ModuleList()
        for i, (dim, depth, heads) in enumerate(zip(dims, cfg.depths, cfg.num_heads)):
            first = sum(cfg.depths[:i])
            self.stages.append(SwinStage(dim, depth, heads, cfg.window_size, cfg.mlp_ratio,
                                         cfg.qkv_bias, rates[first:first + depth], channels_last=True))
        self.feature_info = [dict(channels=d, stride=cfg.patch_size * 2 ** i) for i, d in enumerate(dims)]
        self.norm = nn.LayerNorm(dims[-1]) if cfg.num_classes else nn.Identity()
        self.head = nn.Linear(dims[-1], cfg.num_classes) if cfg.num_classes else nn.Identity()
        self.apply(_init_weights)

    def forward_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``[B, in_chans, H, W]`` (H, W multiples of the patch size) → four ``[B, C_i, H_i, W_i]``."""
        assert x.ndim == 4 and x.shape[1] == self.config.in_chans, f"expected [B, {self.config.in_chans}, H, W]"
        p = self.config.patch_size
        assert x.shape[2] % p == 0 and x.shape[3] % p == 0, f"H, W must be multiples of {p}"
        x = self.patch_embed(x)  # B, H/4, W/4, C
        features = []
        for i, stage in enumerate(self.stages):
            if i > 0:
                x = self.merges[i - 1](x)  # B, H_i, W_i, C_i
            x = stage(x)
            features.append(x.permute(0, 3, 1, 2))  # B, C_i, H_i, W_i
        return features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = self.forward_features(x)[-1]  # B, C, H/32, W/32
        pooled = self.norm(last.permute(0, 2, 3, 1)).mean(dim=(1, 2))  # B, C
        return self.head(pooled)  # B, num_classes


def _init_weights(module: nn.Module) -> None:
    """timm's ViT/Swin initialisation: truncated-normal linear weights, zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.trunc_normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)


@register("swin-t", test_input=(3, 64, 64), tasks=("depth",))
def swin_t(**overrides) -> SwinTransformer:
    """Swin-T: embed 96, depths 2-2-6-2, heads 3-6-12-24, window 7 (28,288,354 parameters)."""
    return SwinTransformer(replace(SWIN_T, **overrides))


@register("swin-s", test_input=(3, 64, 64), tasks=("depth",))
def swin_s(**overrides) -> SwinTransformer:
    """Swin-S: embed 96, depths 2-2-18-2, heads 3-6-12-24, window 7."""
    return SwinTransformer(replace(SWIN_S, **overrides))


@register("swin-b", test_input=(3, 64, 64), tasks=("depth",))
def swin_b(**overrides) -> SwinTransformer:
    """Swin-B: embed 128, depths 2-2-18-2, heads 4-8-16-32, window 7."""
    return SwinTransformer(replace(SWIN_B, **overrides))
