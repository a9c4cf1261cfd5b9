"""Every registered model, on a tiny CPU input (STYLE.md §15): it builds, its outputs have
no NaN, every parameter receives a gradient, and ``forward_features`` agrees with
``feature_info`` where a model offers them. A new variant needs no new test."""
import pytest
import torch

from thesislib import models, utils

NAMES = models.available()


def _tensors(output):
    if isinstance(output, torch.Tensor):
        return [output]
    if isinstance(output, dict):
        output = list(output.values())
    return [t for item in output for t in _tensors(item)]


def test_registry_is_not_empty():
    assert NAMES, "no model is registered"


@pytest.mark.parametrize("name", NAMES)
def test_forward_backward(name):
    utils.seed_everything(0)
    model = models.create(name)
    model.train()
    inputs = [torch.randn(2, *shape) for shape in models.info(name).test_shapes]
    outputs = _tensors(model(*inputs))
    assert outputs, f"{name} returned no tensor"
    for t in outputs:
        assert torch.isfinite(t).all(), f"{name} produced NaN/inf"
    sum(t.float().mean() for t in outputs).backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert not missing, f"{name}: parameters without gradient: {missing[:5]}"


@pytest.mark.parametrize("name", NAMES)
def test_forward_features_match_feature_info(name):
    model = models.create(name).eval()
    if not hasattr(model, "forward_features") or not hasattr(model, "feature_info"):
        pytest.skip(f"{name} is not a dense backbone")
    (c, h, w), = models.info(name).test_shapes
    with torch.no_grad():
        features = model.forward_features(torch.randn(1, c, h, w))
    assert len(features) == len(model.feature_info)
    for feature, spec in zip(features, model.feature_info):
        assert feature.shape[1] == spec["channels"], (name, spec)
        assert feature.shape[-1] == w // spec["stride"], (name, spec)
