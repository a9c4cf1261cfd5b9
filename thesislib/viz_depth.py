"""Chapter 3's pictures: shifted windows and their mask, depth maps beside RGB (Fig. 4.8),
error maps, training curves (Figs. 4.6–4.7) and per-class errors (Figs. 5.10–5.12)."""
from __future__ import annotations

from typing import Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.colors import ListedColormap

from thesislib.models.swin import shifted_window_mask
from thesislib.viz import colorize_depth

__all__ = ["show_depth_comparison", "show_shifted_windows", "show_training_curves",
           "show_errors_by_class"]


def show_shifted_windows(H: int = 8, W: int = 8, window: int = 4) -> plt.Figure:
    """W-MSA windows, the SW-MSA windows after the cyclic shift by ``window // 2``, and the
    attention mask of the bottom-right shifted window (tokens from different regions of the
    image, before the shift, may not attend to each other)."""
    shift = window // 2
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.4))
    r, c = np.arange(H)[:, None], np.arange(W)[None]
    axes[0].imshow((r // window) * (W // window) + c // window, cmap="Pastel1")
    axes[0].set_title(f"W-MSA: windows of {window}×{window}")
    # image pixel (r, c) sits at ((r - s) mod H, (c - s) mod W) after the shift
    shifted = ((r - shift) % H // window) * (W // window) + (c - shift) % W // window
    axes[1].imshow(shifted, cmap="Pastel1")
    axes[1].set_title("SW-MSA windows, in the image")
    # after the shift: which part of the image each token came from (A: kept, B/C: wrapped)
    part = 3 * (r >= H - shift) + (c >= W - shift) + 0 * r
    axes[2].imshow(part, cmap="Pastel2")
    ids = np.roll(np.arange(H * W).reshape(H, W), (-shift, -shift), (0, 1))
    for i in range(H):
        for j in range(W):
            axes[2].text(j, i, str(ids[i, j]), ha="center", va="center", fontsize=7)
    axes[2].set_title("after the cyclic shift (token ids)")
    mask = shifted_window_mask(H, W, H, W, (window, window), (shift, shift))[-1].numpy()
    axes[3].imshow(mask < 0, cmap=ListedColormap(["#2b8cbe", "#eeeeee"]))
    axes[3].set_title("last window: mask (grey = blocked)")
    axes[3].set_xlabel("key token"), axes[3].set_ylabel("query token")
    for ax in axes[:3]:  # the regular window grid the attention runs on
        ax.set_xticks(np.arange(-0.5, W, window)), ax.set_yticks(np.arange(-0.5, H, window))
        ax.grid(color="k", linewidth=1.5), ax.set_xticklabels([]), ax.set_yticklabels([])
    fig.tight_layout()
    return fig


def show_depth_comparison(rgb: np.ndarray, gt: np.ndarray, predictions: dict[str, np.ndarray],
                          max_depth: float = 80.0, error_max: float = 0.5) -> plt.Figure:
    """Rows: RGB and ground truth, then per model its depth map and its absolute relative
    error ``|d - d*| / d`` (left blank where the ground truth has no value)."""
    n = 1 + len(predictions)
    fig, axes = plt.subplots(n, 2, figsize=(10, 1.9 * n + 0.4), squeeze=False)
    valid = (gt > 0) & (gt < max_depth)
    axes[0, 0].imshow(rgb), axes[0, 0].set_title("RGB")
    axes[0, 1].imshow(colorize_depth(np.where(valid, gt, 0), max_depth))
    axes[0, 1].set_title("ground truth (black: none or beyond the cap)")
    for row, (name, pred) in enumerate(predictions.items(), start=1):
        error = np.where(valid, np.abs(pred - gt) / np.maximum(gt, 1e-3), np.nan)
        axes[row, 0].imshow(colorize_depth(pred, max_depth)), axes[row, 0].set_title(name)
        image = axes[row, 1].imshow(error, cmap="inferno", vmin=0, vmax=error_max, interpolation="nearest")
        axes[row, 1].set_title(f"{name}: abs rel error (0–{error_max})")
    if predictions:
        fig.colorbar(image, ax=axes[1:, 1].tolist(), shrink=0.8)
    for ax in axes.ravel():
        ax.axis("off")
    return fig


def show_training_curves(histories: dict[str, Sequence[dict]], keys: Sequence[str] = ("loss",)) -> plt.Figure:
    """The training loss (and any other history key) against the step, one line per model."""
    fig, axes = plt.subplots(1, len(keys), figsize=(4.5 * len(keys), 3.2), squeeze=False)
    for ax, key in zip(axes[0], keys):
        for name, history in histories.items():
            rows = [r for r in history if key in r]
            ax.plot([r["step"] for r in rows], [r[key] for r in rows], label=name)
        ax.set_xlabel("step"), ax.set_title(key), ax.legend()
    fig.tight_layout()
    return fig


def show_errors_by_class(errors: dict[str, dict[str, float]], metric: str = "abs_rel") -> plt.Figure:
    """Grouped bars of ``errors[model][class]``: where each model's depth is worst."""
    names = list(errors)
    classes = list(next(iter(errors.values())))
    x = np.arange(len(classes))
    fig, ax = plt.subplots(figsize=(7, 3.2))
    for i, name in enumerate(names):
        ax.bar(x + (i - (len(names) - 1) / 2) * 0.8 / len(names), [errors[name][c] for c in classes],
               0.8 / len(names), label=name)
    ax.set_xticks(x, classes), ax.set_ylabel(metric), ax.legend()
    ax.set_title(f"{metric} by semantic class of the ground-truth pixel")
    fig.tight_layout()
    return fig


def to_numpy_depth(depth: torch.Tensor) -> np.ndarray:
    """``[1, H, W]`` or ``[H, W]`` tensor → ``[H, W]`` float32 array."""
    return depth.detach().cpu().numpy().reshape(depth.shape[-2:]).astype(np.float32)
