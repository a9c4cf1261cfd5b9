"""Chapter 3's pictures: shifted windows and their mask, depth maps beside RGB (Fig. 4.8),
error maps and per-class errors (Figs. 5.10–5.12). The training curves (Figs. 4.6–4.7) are
``common.plot_history``."""
from __future__ import annotations

from typing import Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.colors import ListedColormap

from thesislib.models.swin import shifted_window_mask
from thesislib.viz.common import colorize_depth

__all__ = ["show_depth_comparison", "show_errors_by_class", "show_shifted_windows"]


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


def _depth_map(depth: np.ndarray | torch.Tensor) -> np.ndarray:
    """``[H, W]``, ``[1, H, W]`` or ``[1, 1, H, W]`` depth (array or tensor) → ``[H, W]`` float32."""
    depth = depth.detach().cpu().numpy() if isinstance(depth, torch.Tensor) else np.asarray(depth)
    return depth.reshape(depth.shape[-2:]).astype(np.float32)


def show_depth_comparison(rgb: np.ndarray, gt: np.ndarray | torch.Tensor,
                          predictions: dict[str, np.ndarray | torch.Tensor],
                          max_depth: float = 80.0, error_max: float = 0.5) -> plt.Figure:
    """Rows: RGB and ground truth, then per model its depth map and its absolute relative
    error ``|d - d*| / d`` (left blank where the ground truth has no value). Depths are
    metres, as arrays or as the tensors a model predicts (``[1, 1, H, W]`` or smaller)."""
    gt = _depth_map(gt)
    predictions = {name: _depth_map(pred) for name, pred in predictions.items()}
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
