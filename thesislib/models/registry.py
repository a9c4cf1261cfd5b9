"""The model registry: a decorator that names a builder, and ``create`` that calls it.

A variant is a small registered function returning the family's shared class with a
modified config (house style, STYLE.md §2.5–2.6); there is no if/elif dispatch. Each entry
also records the input size its family expects in the registry-wide tests (``test_input``,
``[C, H, W]``, small enough for a CPU; a tuple of such shapes for a model with several
inputs, e.g. SiamRPN's template and search region), so that a new variant needs no new test,
and the chapters (``tasks``) it serves, so a chapter's command offers only its own models.
:func:`load` rebuilds any model from a checkpoint: every checkpoint stores the registry name
and the model's config, and ``create(name, **config)`` rebuilds exactly that model.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Callable

import torch.nn as nn

from thesislib.config import ConfigError

#: The chapters' tasks a model may serve (``register(tasks=...)``).
TASKS = ("segmentation", "detection", "tracking", "depth", "distance")


@dataclass(frozen=True)
class ModelInfo:
    """What the registry knows about a name: its builder and a small test input ``[C, H, W]``
    (or a tuple of them, one per positional input of ``forward``)."""

    name: str
    builder: Callable[..., nn.Module]
    test_input: tuple
    tasks: tuple[str, ...] = ()

    @property
    def test_shapes(self) -> tuple[tuple[int, int, int], ...]:
        """The test input shapes, one per positional argument of ``forward``."""
        return self.test_input if isinstance(self.test_input[0], tuple) else (self.test_input,)


_REGISTRY: dict[str, ModelInfo] = {}


def register(name: str, test_input: tuple = (3, 64, 64), tasks: tuple[str, ...] = ()
             ) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Register the decorated builder under ``name`` (lower-case with dashes, e.g. ``"yolov5s-cbam-tr"``).

    Args:
        name: the registry name.
        test_input: ``[C, H, W]`` of a small input the model accepts (a multiple of its stride),
            or a tuple of such shapes for a ``forward`` with several inputs; used by
            ``tests/test_models.py``.
        tasks: the chapters' tasks (:data:`TASKS`) the model serves.
    """
    if name != name.lower() or "_" in name or " " in name:
        raise ValueError(f"model name {name!r} must be lower-case with dashes")
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"model {name!r}: unknown task(s) {unknown}; tasks are {TASKS}")

    def decorator(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY:
            raise ValueError(f"model name {name!r} is registered twice")
        _REGISTRY[name] = ModelInfo(name, fn, tuple(test_input), tuple(tasks))
        return fn

    return decorator


def available(task: str | None = None) -> list[str]:
    """The registered model names, sorted; with ``task``, only those serving it."""
    if task is not None and task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks are {TASKS}")
    return sorted(n for n, i in _REGISTRY.items() if task is None or task in i.tasks)


def info(name: str) -> ModelInfo:
    """The registry entry of ``name``."""
    if name not in _REGISTRY:
        known = ", ".join(available()) or "none yet"
        raise KeyError(f"unknown model {name!r}; registered models: {known}")
    return _REGISTRY[name]


def create(name: str, **overrides) -> nn.Module:
    """Build the model registered as ``name``; keyword arguments override its config."""
    return info(name).builder(**overrides)


def config_dict(model: nn.Module) -> dict:
    """The model's config (``model.config``, a dataclass) as the dict a checkpoint stores."""
    config = getattr(model, "config", None)
    return dataclasses.asdict(config) if dataclasses.is_dataclass(config) else {}


def load(checkpoint: str | os.PathLike, task: str | None = None) -> nn.Module:
    """The model a checkpoint holds, rebuilt from its stored name and config, weights loaded.

    Args:
        checkpoint: a ``ckpt-*.pt`` file the engine wrote.
        task: if given, the model must serve this task (a chapter's ``eval`` passes its own).

    Raises:
        ConfigError: naming the file: not a checkpoint, a name that is not registered, a
            model of another chapter, or weights that do not fit the rebuilt model.
    """
    from thesislib.checkpoint import load_checkpoint  # checkpoint -> utils -> torch; kept lazy

    try:
        state = load_checkpoint(checkpoint)
    except (OSError, RuntimeError, ValueError) as error:
        raise ConfigError(f"checkpoint {checkpoint}: {error}") from error
    name = state["model_name"]
    if name not in _REGISTRY:
        raise ConfigError(f"checkpoint {checkpoint} holds model {name!r}, which is not registered")
    if task is not None and task not in _REGISTRY[name].tasks:
        raise ConfigError(f"checkpoint {checkpoint} holds {name!r}, a model of "
                          f"{', '.join(_REGISTRY[name].tasks) or 'no chapter'}, not of {task}")
    try:
        model = create(name, **(state.get("model_config") or {}))
        load_checkpoint(checkpoint, model, name)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"checkpoint {checkpoint}: {error}") from error
    return model.eval()
