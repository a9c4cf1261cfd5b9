"""Pictures of the detection chapter (thesis §3.1.3, §4.2.3): target assignment, detections,
the panels of the training curves (Fig. 4.10, drawn by ``common.plot_history``),
precision–recall curves (Fig. 4.11) and the ablation (Table 4.7)."""
from __future__ import annotations

from typing import Sequence

import matplotlib.pyplot as plt
import numpy as np

from thesislib.viz.common import draw_boxes

__all__ = ["TRAINING_CURVES", "plot_ablation", "plot_pr_curves", "show_detections", "show_target_assignment"]

#: Fig. 4.10's panels, history key -> title: ``plot_history(runs, TRAINING_CURVES, panels=True)``.
TRAINING_CURVES = {"box": "box loss", "obj": "objectness loss", "cls": "class loss",
                   "eval_precision": "precision", "eval_recall": "recall", "eval_map50": "mAP@0.5"}


def show_target_assignment(image: np.ndarray, box: Sequence[float], level, stride: int,
                           anchors_px: np.ndarray, title: str | None = None) -> plt.Figure:
    """One ground-truth box, the grid of one level, and the cells and anchors assigned to it.

    ``level`` is that level's ``losses.yolo.LevelTargets`` for this single box. The centre
    cell and its two nearest neighbours are shaded; dashed squares show where Eq. 3.8–3.9
    lets each cell's centre go (−0.5 to 1.5 cells), solid outlines the matched anchors.
    """
    fig, ax = plt.subplots(figsize=(10, 10 * image.shape[0] / image.shape[1] + 0.6))
    ax.imshow(image)
    H, W = image.shape[0] // stride, image.shape[1] // stride
    for x in range(W + 1):
        ax.axvline(x * stride - 0.5, color="white", lw=0.3, alpha=0.6)
    for y in range(H + 1):
        ax.axhline(y * stride - 0.5, color="white", lw=0.3, alpha=0.6)
    x1, y1, x2, y2 = box
    ax.add_patch(plt.Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, color="lime", lw=2, label="ground truth"))
    cells = sorted(set(zip(level.gx.tolist(), level.gy.tolist())))
    for k, (gx, gy) in enumerate(cells):
        ax.add_patch(plt.Rectangle((gx * stride, gy * stride), stride, stride, color="orange", alpha=0.45,
                                   label="assigned cells" if k == 0 else None))
        ax.add_patch(plt.Rectangle(((gx - 0.5) * stride, (gy - 0.5) * stride), 2 * stride, 2 * stride,
                                   fill=False, ls="--", color="orange", lw=0.8))
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    for k, a in enumerate(sorted(set(level.anchor.tolist()))):
        w, h = anchors_px[a]
        ax.add_patch(plt.Rectangle((cx - w / 2, cy - h / 2), w, h, fill=False, color="cyan", lw=1.2,
                                   label="matched anchors" if k == 0 else None))
    ax.plot([cx], [cy], "r+", ms=10)
    ax.set_xlim(-0.5, image.shape[1] - 0.5)
    ax.set_ylim(image.shape[0] - 0.5, -0.5)
    ax.axis("off")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or f"stride {stride}: {len(level.image)} positives for one box")
    fig.tight_layout()
    return fig


def show_detections(images: Sequence[np.ndarray], predictions: Sequence[dict], targets: Sequence[dict] | None = None,
                    titles: Sequence[str] | None = None, ncols: int = 1) -> plt.Figure:
    """Images with predicted boxes (orange, with scores) and ground truth (green)."""
    n = len(images)
    nrows = -(-n // ncols)
    h, w = images[0].shape[:2]
    fig, axes = plt.subplots(nrows, ncols, figsize=(10, 10 * nrows * h / w / ncols + 0.4 * nrows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i >= n:
            continue
        image = images[i]
        if targets is not None:
            image = draw_boxes(image, np.asarray(targets[i]["boxes"]), labels=[1] * len(targets[i]["boxes"]))
        pred = predictions[i]
        captions = [f"{s:.2f}" for s in np.asarray(pred["scores"])]
        ax.imshow(draw_boxes(image, np.asarray(pred["boxes"]), labels=[0] * len(captions), captions=captions))
        if titles is not None:
            ax.set_title(titles[i], fontsize=9)
    fig.tight_layout()
    return fig


def plot_pr_curves(curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str = "IoU 0.5") -> plt.Figure:
    """Interpolated precision against recall per model (the curve behind Fig. 4.11's AP)."""
    fig, ax = plt.subplots(figsize=(5, 4))
    for name, (recall, precision) in curves.items():
        ax.plot(recall, precision, label=f"{name} (AP {np.mean(precision):.3f})")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_ablation(rows: Sequence[dict]) -> plt.Figure:
    """mAP@0.5 and mAP@0.5:0.95 differences to plain YOLOv5 per variant, mean ± std over seeds."""
    rows = [r for r in rows if r["variant"]]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    x = np.arange(len(rows))
    for offset, key, label in ((-0.2, "delta_map50", "mAP@0.5"), (0.2, "delta_map50_95", "mAP@0.5:0.95")):
        ax.bar(x + offset, [r[key] for r in rows], 0.4, yerr=[np.nan_to_num(r[f"{key}_std"]) for r in rows],
               capsize=3, label=label)
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(x, [r["thesis_name"].replace("YOLOv5-", "").replace(" (in every backbone C3)", "-C3") for r in rows],
                  rotation=20, fontsize=8)
    ax.set_ylabel("difference to YOLOv5")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig
