"""Chapter 1's pictures: prediction overlays and routing weights over iterations. The
test-loss curves (Fig. 4.4) are ``common.plot_history``; the IoU tables beside the thesis'
(Tables 4.2–4.4, 5.11) are printed with ``study.format_table``."""
from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np

from thesislib.data.frame import SEMANTIC_CLASSES
from thesislib.viz.common import SEMANTIC_PALETTE, class_legend, colorize_semantic

__all__ = ["overlay", "plot_routing_weights", "show_predictions"]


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
    class_legend(axes[-1, len(columns) // 2], SEMANTIC_CLASSES, SEMANTIC_PALETTE)
    fig.subplots_adjust(wspace=0.03, hspace=0.08, left=0.01, right=0.99, top=0.94, bottom=0.06)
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
