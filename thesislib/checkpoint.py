"""Checkpoint files: atomic writes, safe loading, finding the newest good one.

A checkpoint is a plain dict saved with ``torch.save`` and read back with
``torch.load(..., weights_only=True)``, so it holds only tensors, dicts, lists, tuples,
numbers, strings and ``None`` (no pickled classes: loading a file never runs code).
Files are named ``ckpt-<step:08d>.pt`` so that name order is step order. The engine
(``thesislib.engine``) is the main user; notebooks call :func:`load_checkpoint`.
"""
from __future__ import annotations

import csv
import io
import json
import os
import random
import re
import warnings
from pathlib import Path
from typing import Any, Callable, IO

import numpy as np
import torch
import torch.nn as nn

from thesislib.utils import git_hash

__all__ = [
    "FORMAT_VERSION", "check_compatible", "checkpoint_path", "clean_temporary_files",
    "get_rng_state", "latest_checkpoint", "list_checkpoints", "load_checkpoint",
    "prune_checkpoints", "save_checkpoint", "set_rng_state", "write_history",
]

# Bump when the dict layout changes; older files are then refused with a clear message.
FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt-(\d{8})\.pt$")
_TEMP_MARK = ".tmp."
REQUIRED_KEYS = ("format_version", "model_name", "model", "step")


def checkpoint_path(directory: str | os.PathLike, step: int) -> Path:
    """``directory/ckpt-<step:08d>.pt``."""
    return Path(directory) / f"ckpt-{step:08d}.pt"


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> None:
    """Write a file so that a reader sees the old file or the whole new one, never half.

    ``write(f)`` fills a temporary file in the same directory (same file system, so the
    rename is atomic); it is flushed and fsynced before ``os.replace`` moves it over
    ``path``. If the process dies midway, only the temporary file is left behind, and
    :func:`clean_temporary_files` removes it later.
    """
    path = Path(path)
    tmp = path.with_name(f"{path.name}{_TEMP_MARK}{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:  # persist the rename itself; not possible on every OS, harmless to skip there
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def save_checkpoint(
    path: str | os.PathLike,
    model: nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    *,
    step: int = 0,
    model_name: str | None = None,
    model_config: dict | None = None,
    train_config: dict | None = None,
    commit: str | None = None,
    **state: Any,
) -> Path:
    """Atomically save model weights plus everything needed to continue or reproduce.

    Args:
        path: Target file, e.g. ``checkpoint_path(dir, step)``.
        model: Its ``state_dict`` is stored (unwrap DDP first).
        optimizer: Its ``state_dict`` is stored when given.
        step: Optimisation steps done.
        model_name: Registry name (``models.create(model_name, **model_config)``
            rebuilds the network).
        model_config: Keyword arguments of the model's config, as a plain dict.
        train_config: The ``TrainConfig`` as a dict.
        commit: Git hash to record; looked up when ``None``.
        **state: Further weights_only-safe entries (RNG states, history, ...).

    Returns:
        The path written.
    """
    checkpoint = {
        "format_version": FORMAT_VERSION,
        "model_name": model_name,
        "model_config": dict(model_config or {}),
        "train_config": dict(train_config or {}),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "step": int(step),
        "git_hash": commit if commit is not None else git_hash(),
        **state,
    }
    atomic_write(path, lambda f: torch.save(checkpoint, f))
    return Path(path)


def load_checkpoint(
    path: str | os.PathLike, model: nn.Module | None = None, model_name: str | None = None
) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True``; optionally load it into ``model``.

    Args:
        path: A ``ckpt-*.pt`` file.
        model: If given, the weights are checked (:func:`check_compatible`) and loaded
            with ``strict=True``.
        model_name: If given with ``model``, must equal the stored registry name.

    Returns:
        The checkpoint dict (tensors on the CPU).

    Raises:
        ValueError: Unknown format, or ``model`` does not match the stored weights.
        Any ``torch.load`` error for an unreadable file.
    """
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(checkpoint, dict) or any(k not in checkpoint for k in REQUIRED_KEYS):
        raise ValueError(f"{path} is not a thesislib checkpoint (missing {REQUIRED_KEYS})")
    if checkpoint["format_version"] != FORMAT_VERSION:
        raise ValueError(f"{path} has checkpoint format {checkpoint['format_version']}, "
                         f"this thesislib reads format {FORMAT_VERSION}")
    if model is not None:
        check_compatible(checkpoint, model, model_name, path)
        model.load_state_dict(checkpoint["model"], strict=True)
    return checkpoint


def check_compatible(
    checkpoint: dict, model: nn.Module, model_name: str | None, path: str | os.PathLike
) -> None:
    """Raise ``ValueError`` naming ``path`` if ``checkpoint`` is not of this model.

    The registry names must agree when both are known, and the state dict must have
    exactly the model's keys with the same shapes.
    """
    stored = checkpoint.get("model_name")
    if model_name is not None and stored is not None and stored != model_name:
        raise ValueError(f"checkpoint {path} is of model {stored!r}, not {model_name!r}")
    own = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    theirs = {k: tuple(v.shape) for k, v in checkpoint["model"].items()}
    problems = [f"missing {k}" for k in sorted(own.keys() - theirs.keys())]
    problems += [f"unexpected {k}" for k in sorted(theirs.keys() - own.keys())]
    problems += [f"{k}: checkpoint {theirs[k]} vs model {own[k]}"
                 for k in sorted(own.keys() & theirs.keys()) if own[k] != theirs[k]]
    if problems:
        shown = "; ".join(problems[:5]) + (f"; ... {len(problems) - 5} more" if len(problems) > 5 else "")
        raise ValueError(f"checkpoint {path} (model {stored!r}) does not fit this model: {shown}")


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """The ``ckpt-<step>.pt`` files in ``directory``, oldest step first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if _NAME.match(p.name))


def latest_checkpoint(directory: str | os.PathLike) -> tuple[Path, dict, list[Path]] | None:
    """The newest checkpoint in ``directory`` that loads cleanly.

    A newer file that cannot be read (truncated by a crash, corrupted on disk) is
    skipped with a warning naming it, and the previous one is tried.

    Returns:
        ``(path, checkpoint, unreadable_paths)``, or ``None`` if there are no checkpoints.

    Raises:
        RuntimeError: There are checkpoints but none of them can be read.
    """
    candidates = list_checkpoints(directory)
    unreadable: list[Path] = []
    for path in reversed(candidates):
        try:
            return path, load_checkpoint(path), unreadable
        except Exception as error:  # torch.load raises several types for a damaged file
            unreadable.append(path)
            warnings.warn(f"checkpoint {path} cannot be read ({type(error).__name__}: {error}); "
                          "falling back to the previous one", RuntimeWarning, stacklevel=2)
    if unreadable:
        raise RuntimeError(f"no readable checkpoint in {directory}: {[p.name for p in unreadable]}")
    return None


def prune_checkpoints(directory: str | os.PathLike, keep: int) -> None:
    """Delete all but the ``keep`` newest checkpoints (``keep <= 0`` keeps everything)."""
    if keep > 0:
        for path in list_checkpoints(directory)[:-keep]:
            path.unlink(missing_ok=True)


def clean_temporary_files(directory: str | os.PathLike) -> list[Path]:
    """Remove half-written files a killed :func:`atomic_write` left; returns them."""
    directory = Path(directory)
    leftovers = [p for p in directory.glob(f"*{_TEMP_MARK}*") if p.is_file()] if directory.is_dir() else []
    for path in leftovers:
        path.unlink(missing_ok=True)
    return leftovers


def get_rng_state(device: torch.device | str = "cpu") -> dict[str, Any]:
    """Python, NumPy and torch generator states as weights_only-safe values."""
    _, keys, pos, has_gauss, gauss = np.random.get_state()
    version, py_state, py_gauss = random.getstate()
    device = torch.device(device)
    return {
        "python": [version, list(py_state), py_gauss],
        "numpy": {"keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
    }


def set_rng_state(state: dict[str, Any], device: torch.device | str = "cpu") -> None:
    """Restore what :func:`get_rng_state` returned."""
    version, py_state, py_gauss = state["python"]
    random.setstate((version, tuple(py_state), py_gauss))
    numpy = state["numpy"]
    np.random.set_state(("MT19937", numpy["keys"].numpy().astype(np.uint32), numpy["pos"],
                         numpy["has_gauss"], numpy["gauss"]))
    torch.set_rng_state(state["torch"])
    device = torch.device(device)
    if device.type == "cuda" and state.get("cuda") is not None:
        torch.cuda.set_rng_state(state["cuda"], device)


def write_history(history: list[dict[str, Any]], directory: str | os.PathLike) -> None:
    """Write ``history.csv`` and ``history.json`` (one row per logged step) atomically.

    The CSV's columns are the union of the rows' keys, in first-seen order; a value a
    row lacks (an evaluation metric on a step without evaluation) is left empty.
    """
    columns = list(dict.fromkeys(key for row in history for key in row))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, restval="")
    writer.writeheader()
    writer.writerows(history)
    for name, content in (("history.csv", text.getvalue()), ("history.json", json.dumps(history, indent=1))):
        atomic_write(Path(directory) / name, lambda f, data=content.encode(): f.write(data))
