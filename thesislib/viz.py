"""Every picture the book shows. Notebooks call these; no model, loss or metric lives here.

Images are ``[H, W, 3]`` uint8 RGB numpy arrays; figures are matplotlib ``Figure`` objects.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import matplotlib.pyplot as plt
import numpy as np

from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES, VEHICLE_TYPES, Frame

#: One colour per thesis class (vehicle, sky, tree, building, road, traffic sign), close to
#: the CamVid palette of the same classes so that real and synthetic maps read alike.
SEMANTIC_PALETTE = np.array(
    [[64, 0, 128], [128, 128, 128], [128, 128, 0], [128, 0, 0], [128, 64, 128], [192, 128, 128]],
    dtype=np.uint8,
)
IGNORE_COLOUR = np.array([0, 0, 0], dtype=np.uint8)
#: Box colour per vehicle type (Car, Van, Truck).
TYPE_COLOURS = ((0, 255, 0), (255, 200, 0), (255, 60, 60))


def colorize_semantic(semantic: np.ndarray) -> np.ndarray:
    """Label map ``[H, W]`` (thesis classes, 255 ignore) → RGB ``[H, W, 3]``; ignore is black."""
    lut = np.tile(IGNORE_COLOUR, (256, 1))
    lut[: len(SEMANTIC_PALETTE)] = SEMANTIC_PALETTE
    return lut[semantic]


def colorize_depth(depth: np.ndarray, max_depth: float = 80.0, cmap: str = "magma_r") -> np.ndarray:
    """Depth ``[H, W]`` metres → RGB. Zero (no data) and values beyond ``max_depth`` are black.

    The colour scale is linear in inverse depth, as depth papers show it, so that near
    structure keeps its contrast.
    """
    valid = (depth > 0) & (depth <= max_depth)
    inverse = np.zeros_like(depth, dtype=np.float32)
    inverse[valid] = 1.0 / depth[valid]
    lo = 1.0 / max_depth
    hi = max(float(inverse[valid].max()) if valid.any() else lo * 2, lo * 1.0001)
    scaled = np.clip((inverse - lo) / (hi - lo), 0.0, 1.0)
    rgb = (plt.get_cmap(cmap)(1.0 - scaled)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def draw_boxes(
    image: np.ndarray,
    boxes: np.ndarray,
    labels: Sequence[int] | None = None,
    captions: Sequence[str] | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """A copy of ``image`` with ``boxes`` ``[N, 4]`` (x1, y1, x2, y2) drawn, coloured by vehicle type."""
    out = np.ascontiguousarray(image.copy())
    scale = max(0.3, image.shape[0] / 400)
    for i, (x1, y1, x2, y2) in enumerate(np.asarray(boxes, dtype=float)):
        colour = TYPE_COLOURS[int(labels[i]) % len(TYPE_COLOURS)] if labels is not None else TYPE_COLOURS[0]
        p1, p2 = (int(round(x1)), int(round(y1))), (int(round(x2)), int(round(y2)))
        cv2.rectangle(out, p1, p2, colour, thickness)
        if captions is not None:
            cv2.putText(out, captions[i], (p1[0], max(p1[1] - 2, 8)), cv2.FONT_HERSHEY_SIMPLEX,
                        scale, colour, 1, cv2.LINE_AA)
    return out


def frame_captions(frame: Frame, show: Sequence[str] = ("id", "distance")) -> list[str]:
    """Short per-vehicle captions: track id and/or distance in metres."""
    parts = {
        "id": [f"#{t}" for t in frame.track_ids],
        "distance": [f"{d:.0f}m" for d in frame.distances],
        "type": [VEHICLE_TYPES[int(k)] for k in frame.labels],
    }
    return [" ".join(parts[key][i] for key in show) for i in range(len(frame))]


def _legend(ax, names, colours):
    handles = [plt.Rectangle((0, 0), 1, 1, color=np.asarray(c) / 255) for c in colours]
    ax.legend(handles, names, loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=len(names),
              fontsize=7, frameon=False)


def show_frame(frame: Frame, max_depth: float = 80.0, title: str | None = None) -> plt.Figure:
    """The four ground-truth layers of one frame: image, boxes with distances, semantics, depth."""
    height, width = frame.image.shape[:2]
    fig, axes = plt.subplots(2, 2, figsize=(11, 2 * 5.5 * height / width + 1.2))
    panels = [
        (frame.image, "image"),
        (draw_boxes(frame.image, frame.boxes, frame.labels, frame_captions(frame)), "boxes, track ids, distances"),
        (colorize_semantic(frame.semantic), "semantic (black: ignore)"),
        (colorize_depth(frame.depth, max_depth), f"depth (inverse scale, black: sky or > {max_depth:.0f} m)"),
    ]
    for ax, (img, name) in zip(axes.flat, panels):
        ax.imshow(img)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    _legend(axes[1, 0], SEMANTIC_CLASSES, SEMANTIC_PALETTE)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def show_strip(images: Sequence[np.ndarray], titles: Sequence[str] | None = None, ncols: int = 3,
               width: float = 11.0) -> plt.Figure:
    """Images in a grid, e.g. a sequence of frames with their tracks drawn."""
    nrows = int(np.ceil(len(images) / ncols))
    h, w = images[0].shape[:2]
    fig, axes = plt.subplots(nrows, ncols, figsize=(width, width / ncols * h / w * nrows + 0.4 * nrows),
                             squeeze=False)
    for k, ax in enumerate(axes.flat):
        ax.axis("off")
        if k < len(images):
            ax.imshow(images[k])
            if titles is not None:
                ax.set_title(titles[k], fontsize=9)
    fig.tight_layout()
    return fig


def overlay_sparse_depth(image: np.ndarray, depth: np.ndarray, max_depth: float = 80.0,
                         point_size: float = 0.6) -> plt.Figure:
    """Sparse depth (0 = no data) drawn as coloured points over the image, near = bright."""
    v, u = np.nonzero(depth)
    fig, ax = plt.subplots(figsize=(11, 11 * image.shape[0] / image.shape[1] + 0.3))
    ax.imshow(image)
    points = ax.scatter(u, v, c=np.minimum(depth[v, u], max_depth), s=point_size, cmap="turbo_r",
                        vmin=0, vmax=max_depth, linewidths=0)
    fig.colorbar(points, ax=ax, fraction=0.02, pad=0.01, label="depth [m]")
    ax.axis("off")
    fig.tight_layout()
    return fig


def class_histogram(pixel_counts: dict[str, np.ndarray], names: Sequence[str] = SEMANTIC_CLASSES) -> plt.Figure:
    """Bar chart of the pixel share of each class, one group of bars per data source."""
    fig, ax = plt.subplots(figsize=(8, 3))
    width = 0.8 / len(pixel_counts)
    x = np.arange(len(names))
    for k, (source, counts) in enumerate(pixel_counts.items()):
        share = 100 * counts / max(counts.sum(), 1)
        ax.bar(x + k * width - 0.4 + width / 2, share, width, label=source)
    ax.set_xticks(x, names)
    ax.set_ylabel("pixels [%]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def distance_histogram(distances: dict[str, np.ndarray], bins=np.arange(0, 85, 5)) -> plt.Figure:
    """Histogram of vehicle distances [m], one series per data source, with the thesis' ranges."""
    fig, ax = plt.subplots(figsize=(8, 3))
    for source, values in distances.items():
        ax.hist(values, bins=bins, alpha=0.6, label=f"{source} (n={len(values)})", density=True)
    for edge in (10, 20):  # the thesis reports distance errors for 0-10, 10-20 and > 20 m (Table 4.10)
        ax.axvline(edge, color="k", lw=0.8, ls="--")
    ax.set_xlabel("distance z [m]")
    ax.set_ylabel("density")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def pixel_counts(semantic_maps: Sequence[np.ndarray], num_classes: int = len(SEMANTIC_CLASSES)) -> np.ndarray:
    """Pixels per class over label maps, ignoring ``IGNORE_INDEX``."""
    total = np.zeros(num_classes, dtype=np.int64)
    for semantic in semantic_maps:
        valid = semantic[semantic != IGNORE_INDEX]
        total += np.bincount(valid.ravel(), minlength=num_classes)[:num_classes]
    return total
