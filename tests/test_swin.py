"""Swin Transformer: numerics against timm 1.0.31, and window attention against a naive
per-token implementation on sizes that need padding, shifting and window shrinking."""
import pytest
import torch

from thesislib import models, utils
from thesislib.models import swin
from thesislib.models.swin_convert import convert_timm_swin, timm_key

timm = pytest.importorskip("timm")


def _loaded_pair(timm_kwargs, cfg):
    utils.seed_everything(0)
    if isinstance(timm_kwargs, str):
        ref = timm.create_model(timm_kwargs, pretrained=False)
    else:
        ref = timm.models.swin_transformer.SwinTransformer(**timm_kwargs)
    ours = swin.SwinTransformer(cfg)
    ours.load_state_dict(convert_timm_swin(ref.state_dict(), ours), strict=True)
    return ref.eval(), ours.eval()


def test_swin_t_matches_timm_at_224():
    ref, ours = _loaded_pair("swin_tiny_patch4_window7_224", swin.SWIN_T)
    assert utils.count_parameters(ours) == utils.count_parameters(ref) == 28_288_354
    assert utils.count_parameters(models.create("swin-t")) == 28_288_354
    x = torch.randn(1, 3, 224, 224)
    with torch.no_grad():
        ours_features = ours.forward_features(x)
        ref_features = ref.forward_intermediates(x, intermediates_only=True)
        assert len(ours_features) == len(ref_features) == 4
        for a, b, spec in zip(ours_features, ref_features, ours.feature_info):
            assert a.shape == b.shape == (1, spec["channels"], 224 // spec["stride"], 224 // spec["stride"])
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(ours(x), ref(x), atol=1e-5, rtol=1e-5)


def test_small_swin_matches_timm_on_a_rectangular_input():
    """Dynamic sizes: timm builds masks on the fly; 224×448 needs no padding at any stage."""
    cfg = swin.SwinConfig(embed_dim=24, depths=(1, 2, 2, 2), num_heads=(1, 2, 4, 8), num_classes=10)
    timm_kwargs = dict(img_size=(224, 448), embed_dim=24, depths=(1, 2, 2, 2), num_heads=(1, 2, 4, 8),
                       num_classes=10, window_size=7, strict_img_size=False)
    ref, ours = _loaded_pair(timm_kwargs, cfg)
    x = torch.randn(1, 3, 224, 448)
    with torch.no_grad():
        torch.testing.assert_close(ours(x), ref(x), atol=1e-5, rtol=1e-5)


def test_converter_checks_names_and_shapes():
    ref = timm.models.swin_transformer.SwinTransformer(embed_dim=24, depths=(1, 1, 2, 1),
                                                       num_heads=(1, 2, 4, 8), num_classes=10)
    assert timm_key("layers.2.downsample.reduction.weight") == "merges.1.reduction.weight"
    assert timm_key("layers.0.blocks.1.attn.qkv.bias") == "stages.0.blocks.1.attn.qkv.bias"
    with pytest.raises(ValueError, match="shape"):
        convert_timm_swin(ref.state_dict(), swin.SwinTransformer(replace_cfg(num_classes=11)))
    with pytest.raises(KeyError):
        convert_timm_swin(ref.state_dict(), swin.SwinTransformer(replace_cfg(depths=(1, 1, 1, 1))))


def replace_cfg(**kw):
    base = dict(embed_dim=24, depths=(1, 1, 2, 1), num_heads=(1, 2, 4, 8), num_classes=10)
    return swin.SwinConfig(**{**base, **kw})


def test_window_partition_round_trip():
    x = torch.randn(2, 14, 21, 5)
    windows = swin.window_partition(x, 7)
    assert windows.shape == (2 * 2 * 3, 7, 7, 5)
    torch.testing.assert_close(windows[1], x[0, :7, 7:14])  # image-major, then row-major windows
    torch.testing.assert_close(swin.window_reverse(windows, 7, 14, 21), x)
    torch.testing.assert_close(swin.window_reverse(swin.window_partition(x, (7, 3)), (7, 3), 14, 21), x)


def _naive_attention(block, x):
    """(S)W-MSA written per token pair: a pair attends iff it shares a window of the shifted,
    padded partition, both tokens are real, and it is no further apart in the image than
    the window (i.e. the cyclic shift did not wrap between them)."""
    B, H, W, C = x.shape
    (wh, ww), (sh, sw) = block.window_and_shift(H, W)
    Hp, Wp = H + (-H) % wh, W + (-W) % ww
    r, c = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    r, c = r.flatten(), c.flatten()
    win = ((r - sh) % Hp // wh) * Wp + (c - sw) % Wp // ww
    dr, dc = r[:, None] - r[None], c[:, None] - c[None]
    allowed = (win[:, None] == win[None]) & (dr.abs() < wh) & (dc.abs() < ww)
    attn, M = block.attn, block.attn.window_size
    index = ((dr + M - 1) * (2 * M - 1) + dc + M - 1).clamp(0, (2 * M - 1) ** 2 - 1)
    bias = attn.relative_position_bias_table[index].permute(2, 0, 1)  # h, T, T
    heads, d = attn.num_heads, C // attn.num_heads
    q, k, v = attn.qkv(x.reshape(B, H * W, C)).view(B, H * W, 3, heads, d).permute(2, 0, 3, 1, 4)
    logits = (q @ k.transpose(-1, -2)) * d ** -0.5 + bias
    weights = logits.masked_fill(~allowed, float("-inf")).softmax(-1)
    out = (weights @ v).transpose(1, 2).reshape(B, H * W, C)
    return attn.proj(out).view(B, H, W, C)


@pytest.mark.parametrize("size", [(14, 14), (10, 17), (5, 12), (3, 4), (8, 8)])
@pytest.mark.parametrize("shift", [0, 3])
def test_window_attention_matches_naive(size, shift):
    utils.seed_everything(1)
    block = swin.SwinTransformerBlock(dim=8, num_heads=2, window_size=7, shift_size=shift).eval()
    torch.nn.init.normal_(block.attn.relative_position_bias_table, std=1.0)  # make B matter
    x = torch.randn(2, *size, 8)
    with torch.no_grad():
        torch.testing.assert_close(block._attention(x), _naive_attention(block, x), atol=1e-5, rtol=1e-4)


def test_shift_mask_changes_the_result():
    """The naive test would pass an unmasked shift if no window wrapped: make sure one does."""
    utils.seed_everything(2)
    block = swin.SwinTransformerBlock(dim=8, num_heads=2, window_size=4, shift_size=2).eval()
    x = torch.randn(1, 8, 8, 8)
    with torch.no_grad():
        masked = block._attention(x)
        shifted = swin.window_partition(torch.roll(x, (-2, -2), (1, 2)), 4).reshape(-1, 16, 8)
        unmasked = swin.window_reverse(block.attn(shifted).view(-1, 4, 4, 8), 4, 8, 8)
        unmasked = torch.roll(unmasked, (2, 2), (1, 2))
    assert not torch.allclose(masked, unmasked, atol=1e-3)
    # the first shifted window covers image rows/cols 2..5 and does not wrap
    torch.testing.assert_close(masked[:, 2:6, 2:6], unmasked[:, 2:6, 2:6])


def test_swin_stage_is_a_channels_first_block():
    stage = swin.SwinStage(dim=16, depth=2, num_heads=2, window_size=7)
    assert [b.shift_size for b in stage.blocks] == [0, 3]
    x = torch.randn(2, 16, 20, 13, requires_grad=True)
    y = stage(x)
    assert y.shape == x.shape
    y.sum().backward()
    assert torch.isfinite(x.grad).all()


@pytest.mark.parametrize("hw", [(32, 32), (96, 160), (128, 416)])
def test_swin_runs_on_multiples_of_32(hw):
    model = swin.SwinTransformer(swin.SWIN_NANO).eval()
    with torch.no_grad():
        features = model.forward_features(torch.randn(1, 3, *hw))
    for feature, spec in zip(features, model.feature_info):
        assert feature.shape[1:] == (spec["channels"], hw[0] // spec["stride"], hw[1] // spec["stride"])
        assert torch.isfinite(feature).all()
