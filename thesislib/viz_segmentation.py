"""Chapter 1's pictures and tables: prediction overlays, test-loss curves (Fig. 4.4),
routing weights over iterations, IoU tables beside the thesis' (Tables 4.2–4.4, 5.11)."""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np

from thesislib.data.frame import SEMANTIC_CLASSES
from thesislib.viz import SEMANTIC_PALETTE, _legend, colorize_semantic

__all__ = ["format_table", "image_from_tensor", "overlay", "plot_curves", "plot_routing_weights",
           "show_predictions"]


def image_from_tensor(x) -> np.ndarray:
    """A ``[3, H, W]`` image in [-1, 1] (tensor or array) → ``[H, W, 3]`` uint8."""
    x = np.asarray(x.detach().cpu() if hasattr(x, "detach") else x)
    return np.clip((x.transpose(1, 2, 0) + 1) * 127.5, 0, 255).round().astype(np.uint8)


def overlay(image: np.ndarray, label: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """Class colours blended over an image; ignored pixels keep the image."""
    colour = colorize_semantic(label).astype(np.float32)
    mixed = (1 - alpha) * image.astype(np.float32) + alpha * colour
    return np.where((label == 255)[..., None], image, mixed).round().astype(np.uint8)


def show_predictions(images: Sequence[np.ndarray], labels: Sequence[np.ndarray],
                     predictions: Mapping[str, Sequence[np.ndarray]], width: float = 12.0) -> plt.Figure:
    """One row per image: the image, its ground truth, then each model's prediction overlaid."""
    columns = ["image", "ground truth", *predictions]
    fig, axes = plt.subplots(len(images), len(columns), squeeze=False,
                             figsize=(width, width / len(columns) * len(images) * labels[0].shape[0] / labels[0].shape[1]
                                      + 0.6))
    for r, (image, label) in enumerate(zip(images, labels)):
        panels = [image, overlay(image, label)] + [overlay(image, p[r]) for p in predictions.values()]
        for c, panel in enumerate(panels):
            axes[r, c].imshow(panel)
            axes[r, c].axis("off")
            if r == 0:
                axes[r, c].set_title(columns[c], fontsize=9)
    _legend(axes[-1, len(columns) // 2], SEMANTIC_CLASSES, SEMANTIC_PALETTE)
    fig.subplots_adjust(wspace=0.03, hspace=0.08, left=0.01, right=0.99, top=0.94, bottom=0.06)
    return fig


def plot_curves(histories: Mapping[str, Sequence[Mapping[str, Any]]], key: str = "eval_loss",
                ylabel: str = "test loss", title: str | None = None) -> plt.Figure:
    """``key`` against step for each model's engine history (Fig. 4.4: test loss)."""
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for name, history in histories.items():
        rows = [h for h in history if key in h]
        ax.plot([h["step"] for h in rows], [h[key] for h in rows], marker="o", ms=3, label=name)
    ax.set_xlabel("training step")
    ax.set_ylabel(ylabel)
    ax.set_title(title or "")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_routing_weights(weights_per_iteration: Sequence[np.ndarray], labels: Sequence[str]) -> plt.Figure:
    """Routing weight of each child (one line per child) after 1, 2, ... iterations."""
    weights = np.asarray(weights_per_iteration)  # [iterations, children]
    fig, ax = plt.subplots(figsize=(5, 3))
    for child, label in enumerate(labels):
        ax.plot(np.arange(1, len(weights) + 1), weights[:, child], marker="o", label=label)
    ax.set_xlabel("routing iterations")
    ax.set_ylabel("weight α of the child")
    ax.set_xticks(np.arange(1, len(weights) + 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def format_table(rows: Sequence[Sequence[Any]], headers: Sequence[str], digits: int = 3) -> str:
    """A plain-text table; floats with ``digits`` decimals, NaN as ``-``."""
    def cell(v):
        if isinstance(v, float):
            return "-" if np.isnan(v) else f"{v:.{digits}f}"
        return str(v)
    text = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in text)) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.rjust(w) for v, w in zip(r, widths)) for r in text]
    return "\n".join(lines)
