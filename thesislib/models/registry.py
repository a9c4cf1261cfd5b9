"""The model registry: a decorator that names a builder, and ``create`` that calls it.

A variant is a small registered function returning the family's shared class with a
modified config (house style, STYLE.md §2.5–2.6); there is no if/elif dispatch. Each entry
also records the input size its family expects in the registry-wide tests (``test_input``,
``[C, H, W]``, small enough for a CPU; a tuple of such shapes for a model with several
inputs, e.g. SiamRPN's template and search region), so that a new variant needs no new test.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch.nn as nn


@dataclass(frozen=True)
class ModelInfo:
    """What the registry knows about a name: its builder and a small test input ``[C, H, W]``
    (or a tuple of them, one per positional input of ``forward``)."""

    name: str
    builder: Callable[..., nn.Module]
    test_input: tuple

    @property
    def test_shapes(self) -> tuple[tuple[int, int, int], ...]:
        """The test input shapes, one per positional argument of ``forward``."""
        return self.test_input if isinstance(self.test_input[0], tuple) else (self.test_input,)


_REGISTRY: dict[str, ModelInfo] = {}


def register(name: str, test_input: tuple = (3, 64, 64)
             ) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Register the decorated builder under ``name`` (lower-case with dashes, e.g. ``"yolov5s-cbam-tr"``).

    Args:
        name: the registry name.
        test_input: ``[C, H, W]`` of a small input the model accepts (a multiple of its stride),
            or a tuple of such shapes for a ``forward`` with several inputs; used by
            ``tests/test_models.py``.
    """
    if name != name.lower() or "_" in name or " " in name:
        raise ValueError(f"model name {name!r} must be lower-case with dashes")

    def decorator(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY:
            raise ValueError(f"model name {name!r} is registered twice")
        _REGISTRY[name] = ModelInfo(name, fn, tuple(test_input))
        return fn

    return decorator


def available() -> list[str]:
    """The registered model names, sorted."""
    return sorted(_REGISTRY)


def info(name: str) -> ModelInfo:
    """The registry entry of ``name``."""
    if name not in _REGISTRY:
        known = ", ".join(available()) or "none yet"
        raise KeyError(f"unknown model {name!r}; registered models: {known}")
    return _REGISTRY[name]


def create(name: str, **overrides) -> nn.Module:
    """Build the model registered as ``name``; keyword arguments override its config."""
    return info(name).builder(**overrides)
