"""The model registry: a decorator that names a builder, and ``create`` that calls it.

A variant is a small registered function returning the family's shared class with a
modified config (house style, STYLE.md §2.5–2.6); there is no if/elif dispatch.
"""
from __future__ import annotations

from typing import Callable

import torch.nn as nn

_BUILDERS: dict[str, Callable[..., nn.Module]] = {}


def register(name: str) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Register ``fn`` under ``name`` (lower-case with dashes, e.g. ``"yolov5s-cbam-tr"``)."""
    if name != name.lower() or "_" in name or " " in name:
        raise ValueError(f"model name {name!r} must be lower-case with dashes")

    def decorator(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _BUILDERS:
            raise ValueError(f"model name {name!r} is registered twice")
        _BUILDERS[name] = fn
        return fn

    return decorator


def available() -> list[str]:
    """The registered model names, sorted."""
    return sorted(_BUILDERS)


def create(name: str, **overrides) -> nn.Module:
    """Build the model registered as ``name``; keyword arguments override its config."""
    if name not in _BUILDERS:
        known = ", ".join(available()) or "none yet"
        raise KeyError(f"unknown model {name!r}; registered models: {known}")
    return _BUILDERS[name](**overrides)
