"""Pictures every chapter shares: colour maps for labels and depth, boxes, image grids,
the data overview of the data page, and :func:`plot_history`, the one training-curve plot.

Images are ``[H, W, 3]`` uint8 RGB numpy arrays; figures are matplotlib ``Figure`` objects.
No model, loss or metric lives here.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import cv2
import matplotlib.pyplot as plt
import numpy as np

from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES, VEHICLE_TYPES, Frame

__all__ = ["IGNORE_COLOUR", "SEMANTIC_PALETTE", "TYPE_COLOURS", "class_histogram", "class_legend", "colorize_depth",
           "colorize_semantic", "distance_histogram", "draw_boxes", "frame_captions", "overlay_sparse_depth",
           "pixel_counts", "plot_history", "show_frame", "show_strip"]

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


def class_legend(ax, names: Sequence[str], colours: Sequence) -> None:
    """A legend of colour patches (0–255 RGB) under ``ax``, e.g. the semantic classes."""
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
    class_legend(axes[1, 0], SEMANTIC_CLASSES, SEMANTIC_PALETTE)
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


def plot_history(history: Sequence[Mapping[str, Any]] | Mapping[str, Sequence[Mapping[str, Any]]],
                 keys: str | Sequence[str] | Mapping[str, str] = "loss", ax: plt.Axes | None = None, *,
                 panels: bool = False, ncols: int = 3, log: bool = False, xlabel: str = "step",
                 ylabel: str | None = None, title: str | None = None) -> plt.Figure:
    """Logged values against the training step, from ``engine.Trainer``'s history: the
    training curves of every chapter (Figs. 4.4, 4.6–4.7, 4.10, 4.15).

    Args:
        history: one run's history (a list of rows, each with ``"step"``), or several runs
            as ``{name: history}``, one line per run labelled with its name.
        keys: the logged keys to plot: a key, a sequence of keys, or ``{key: label}`` to name
            them. Keys starting with ``eval`` (logged every ``eval_every`` steps only) get a
            marker on each point.
        ax: the axes to draw on (one panel); a new figure when ``None``.
        panels: one panel per key, ``ncols`` to a row, titled with the key's label;
            otherwise every key on one axes, one line per run and key.
        log: a logarithmic y axis (losses spanning decades).
        ylabel, title: of the one axes (``ylabel`` defaults to a lone key's label); with
            ``panels``, ``ylabel`` goes on every panel and ``title`` above them all.

    Raises:
        ValueError: a key that no row of a run has (a misspelt key would draw nothing), or
            ``panels`` together with ``ax``.
    """
    runs = dict(history) if isinstance(history, Mapping) else {None: history}
    labels = (dict(keys) if isinstance(keys, Mapping) else
              {key: key for key in ([keys] if isinstance(keys, str) else keys)})
    if not labels:
        raise ValueError("plot_history: keys is empty, name at least one logged key")
    if panels:
        if ax is not None:
            raise ValueError("plot_history: panels=True draws its own figure, do not pass ax")
        cols = min(ncols, len(labels))
        rows = -(-len(labels) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
        for spare in axes.flat[len(labels):]:
            spare.axis("off")
        groups = [(a, {key: label}) for a, (key, label) in zip(axes.flat, labels.items())]
        own_figure = True
    else:
        own_figure = ax is None
        fig, ax = plt.subplots(figsize=(6, 3.4)) if own_figure else (ax.figure, ax)
        groups = [(ax, labels)]
    for a, group in groups:
        for key, label in group.items():
            for name, run in runs.items():
                points = [(row["step"], row[key]) for row in run if key in row]
                if not points:
                    raise ValueError(f"plot_history: no row of {'the history' if name is None else repr(name)} "
                                     f"has the key {key!r}")
                steps, values = zip(*points)
                # a line is named by its run and, where an axes holds several keys, its key
                line_label = ": ".join(str(p) for p in (name, label if len(group) > 1 else None) if p is not None)
                a.plot(steps, values, marker="o" if key.startswith("eval") else None, ms=3,
                       label=line_label or None)
        a.set(xlabel=xlabel, yscale="log" if log else "linear")
        a.grid(alpha=0.3)
        only = next(iter(group.values())) if len(group) == 1 else ""  # the label of a lone key
        if panels:
            a.set(title=only, ylabel=ylabel or "")
        else:
            a.set(ylabel=ylabel or only, title=title or "")
    first = groups[0][0]
    if first.get_legend_handles_labels()[0]:
        first.legend(fontsize=8)
    if panels and title:
        fig.suptitle(title)
    if own_figure:
        fig.tight_layout()
    return fig
