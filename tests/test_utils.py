"""thesislib.utils: parameter and FLOP counts (cross-checked against torch's own
counter), seeding, determinism switches and provenance helpers."""
from __future__ import annotations

import random
import subprocess

import numpy as np
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from torch.utils.flop_counter import FlopCounterMode

from thesislib import utils
from thesislib.utils import count_flops, count_parameters, seed_everything, set_deterministic


def reference_flops(model: nn.Module, *inputs, train_mode: bool = False) -> int:
    """torch.utils.flop_counter's total (2 x MACs) for one forward."""
    model.train(train_mode)
    with torch.set_grad_enabled(train_mode), FlopCounterMode(display=False) as counter:
        model(*inputs)
    return counter.get_total_flops()


# --- parameters ------------------------------------------------------------------------

def test_count_parameters_known_layers():
    assert count_parameters(nn.Linear(10, 5)) == 55  # 10*5 weights + 5 biases
    assert count_parameters(nn.Conv2d(3, 8, 3, bias=False)) == 8 * 3 * 9
    assert count_parameters(nn.BatchNorm2d(16)) == 32  # running stats are buffers


def test_count_parameters_trainable_only_and_tied_weights():
    model = nn.Sequential(nn.Linear(10, 5), nn.Linear(5, 2))
    model[0].requires_grad_(False)
    assert count_parameters(model) == 55 + 12
    assert count_parameters(model, trainable_only=True) == 12
    tied = nn.Sequential(nn.Embedding(7, 4), nn.Linear(4, 7, bias=False))
    tied[1].weight = tied[0].weight
    assert count_parameters(tied) == 28


# --- FLOPs: hand-worked values ---------------------------------------------------------

def test_count_flops_single_conv_by_hand():
    # 8 x 16 x 16 outputs, each 3 channels x 3 x 3 kernel MACs; the bias is not counted.
    conv = nn.Conv2d(3, 8, 3, padding=1)
    assert count_flops(conv, torch.randn(1, 3, 16, 16)) == 2 * (8 * 16 * 16) * (3 * 9)
    # Groups and stride: 8 x 4 x 4 outputs, each sees 4/2 channels x 9 taps.
    grouped = nn.Conv2d(4, 8, 3, stride=2, padding=1, groups=2)
    assert count_flops(grouped, torch.randn(1, 4, 8, 8)) == 2 * (8 * 4 * 4) * (2 * 9)
    # Batch of 3 triples it.
    assert count_flops(conv, torch.randn(3, 3, 16, 16)) == 3 * 2 * (8 * 16 * 16) * 27


def test_count_flops_conv_transpose_and_linear_by_hand():
    # Each of 2 x 4 x 4 inputs is scattered to 3 channels x 2 x 2 taps.
    up = nn.ConvTranspose2d(2, 3, 2, stride=2)
    assert count_flops(up, torch.randn(1, 2, 4, 4)) == 2 * (2 * 4 * 4) * (3 * 4)
    assert count_flops(nn.Linear(10, 5), torch.randn(4, 10)) == 2 * 4 * 10 * 5


def test_count_flops_attention_by_hand():
    q, k, v = torch.randn(2, 4, 8, 16), torch.randn(2, 4, 10, 16), torch.randn(2, 4, 10, 12)

    class Attend(nn.Module):
        def forward(self, q, k, v):
            return F.scaled_dot_product_attention(q, k, v)

    # q k^T: 8 x 10 dot products of length 16; then 8 x 12 of length 10; per batch-head.
    expected = 2 * 2 * 4 * (8 * 10 * 16 + 8 * 12 * 10)
    assert count_flops(Attend(), q, k, v) == expected
    # With head dims 16 != 12 torch takes the math path, which flop_counter sees. (With
    # equal dims the CPU flash kernel runs, which flop_counter does not count at all.)
    assert reference_flops(Attend(), q, k, v) == expected


def test_count_flops_restores_training_flag():
    model = nn.Sequential(nn.Linear(4, 4), nn.Dropout(0.5))
    count_flops(model.train(), torch.randn(2, 4))
    assert model.training and model[1].training
    count_flops(model.eval(), torch.randn(2, 4))
    assert not model.training


# --- FLOPs: cross-checks against torch.utils.flop_counter -----------------------------

def test_count_flops_resnet18_matches_flop_counter():
    torch.manual_seed(0)
    model = torchvision.models.resnet18()
    x = torch.randn(1, 3, 224, 224)
    ours = count_flops(model, x)
    assert ours == reference_flops(model, x)
    # The published figure: 1.82 GMACs = 3.63 GFLOPs at 224 x 224 (convolutions + fc).
    assert ours == pytest.approx(3.63e9, rel=2e-3)


class TinyTransformer(nn.Module):
    """Every matmul flavour a transformer block uses: linear, @, bmm, baddbmm, addmm,
    einsum (scaled_dot_product_attention is checked on its own above)."""

    def __init__(self, dim: int = 16, heads: int = 2) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.mix = nn.Parameter(torch.randn(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, C = x.shape
        q, k, v = self.qkv(x).reshape(B, T, 3, self.heads, C // self.heads).permute(2, 0, 3, 1, 4)
        attn = (q @ k.transpose(-2, -1)).softmax(-1)  # [B, nh, T, T]
        y = attn @ v  # [B, nh, T, hs]
        y = y.transpose(1, 2).reshape(B, T, C)  # [B, T, C]
        y = torch.bmm(y, self.mix.expand(B, C, C))  # [B, T, C]
        y = torch.baddbmm(y, y, self.mix.expand(B, C, C))
        y = torch.einsum("btc,cd->btd", y, self.mix)  # [B, T, C]
        flat = torch.addmm(self.proj.bias, y.reshape(B * T, C), self.mix)  # [B*T, C]
        return self.proj(flat.reshape(B, T, C))


def test_count_flops_transformer_ops_match_flop_counter():
    torch.manual_seed(0)
    model, x = TinyTransformer(), torch.randn(3, 5, 16)
    ours = count_flops(model, x)
    assert ours == reference_flops(model, x)
    assert ours > 2 * 3 * 5 * 16 * 48  # more than the qkv projection alone: the rest is counted


def test_count_flops_multihead_attention_matches_flop_counter():
    # In eval mode nn.MultiheadAttention runs a fused kernel that flop_counter counts as
    # zero; in train mode it decomposes into ops flop_counter sees. Ours counts either.
    torch.manual_seed(0)
    mha, x = nn.MultiheadAttention(32, 4, batch_first=True), torch.randn(2, 5, 32)

    class SelfAttention(nn.Module):
        def __init__(self):
            super().__init__()
            self.mha = mha

        def forward(self, x):
            return self.mha(x, x, x)[0]

    model = SelfAttention()
    expected = reference_flops(model, x, train_mode=True)
    assert expected == 2 * (4 * 10 * 32 * 32 + 2 * 2 * 5 * 5 * 32)  # projections + attention
    assert count_flops(model, x) == expected


def test_count_flops_conv_transpose_net_matches_flop_counter():
    torch.manual_seed(0)
    model = nn.Sequential(
        nn.Conv2d(3, 8, 3, stride=2, padding=1), nn.BatchNorm2d(8), nn.ReLU(),
        nn.ConvTranspose2d(8, 4, 4, stride=2, padding=1),
        nn.ConvTranspose2d(4, 6, 3, padding=1, groups=2, dilation=1),
        nn.Flatten(2), nn.Conv1d(6, 2, 5, padding=2),
    )
    x = torch.randn(2, 3, 12, 12)
    assert count_flops(model, x) == reference_flops(model, x)


# --- seeds, determinism, provenance ----------------------------------------------------

def draws() -> tuple:
    return random.random(), float(np.random.rand()), torch.rand(3).tolist()


def test_seed_everything_reproduces_all_generators():
    g1 = seed_everything(7)
    first = draws() + (torch.rand(2, generator=g1).tolist(),)
    g2 = seed_everything(7)
    second = draws() + (torch.rand(2, generator=g2).tolist(),)
    assert first == second
    seed_everything(8)
    assert draws() != first[:3]


@pytest.fixture
def restore_torch_settings():
    cudnn = torch.backends.cudnn
    saved = (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled(),
             cudnn.benchmark, cudnn.deterministic)
    yield
    torch.set_num_threads(saved[0])
    torch.use_deterministic_algorithms(saved[1])
    cudnn.benchmark, cudnn.deterministic = saved[2:]


def test_set_deterministic_switches(restore_torch_settings, monkeypatch):
    monkeypatch.delenv("CUBLAS_WORKSPACE_CONFIG", raising=False)
    set_deterministic(threads=1)
    assert torch.are_deterministic_algorithms_enabled()
    assert torch.backends.cudnn.deterministic and not torch.backends.cudnn.benchmark
    assert torch.get_num_threads() == 1
    assert utils.os.environ["CUBLAS_WORKSPACE_CONFIG"] == ":4096:8"
    set_deterministic(False)
    assert not torch.are_deterministic_algorithms_enabled()


def test_git_hash_never_raises(monkeypatch):
    assert utils.git_hash() != ""

    def broken(*args, **kwargs):
        raise OSError("no git")

    monkeypatch.setattr(subprocess, "run", broken)
    assert utils.git_hash() == "unknown"


def test_environment_info_fields():
    info = utils.environment_info()
    assert info["torch"] == torch.__version__ and info["numpy"] == np.__version__
    assert info["torch_threads"] == torch.get_num_threads() and info["cpu_count"] >= 1
    assert {"python", "platform", "git_hash"} <= info.keys()


def test_default_threads_follows_omp_num_threads(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert utils.default_threads() == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert utils.default_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "two")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS"):
        utils.default_threads()


def test_assert_bound_records_before_it_fails(capsys, monkeypatch):
    monkeypatch.setattr(utils, "BOUND_CHECKS", [])
    utils.assert_bound("mIoU", 0.52, lower=0.47)
    assert "mIoU: 0.520 (floor 0.47)" in capsys.readouterr().out
    with pytest.raises(AssertionError, match="above its ceiling 0.25"):
        utils.assert_bound("abs_rel", 0.3, upper=0.25)
    assert [c["value"] for c in utils.BOUND_CHECKS] == [0.52, 0.3]
    with pytest.raises(ValueError, match="lower, upper"):
        utils.assert_bound("nothing", 1.0)
