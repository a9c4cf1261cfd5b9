"""Benchmark the tracking pieces: MultiTracker frames/s with 10 and 50 vehicles, and
``clear_mot`` beside py-motmetrics on a 1,000-frame, 50-object sequence, in one run.

Detections are synthetic boxes moving on straight lines with noise, so the numbers measure
the association and the trackers, not a detector.

    .venv/bin/python benchmarks/bench_tracking.py [--frames 30] [--siamrpn-width 0.25] [--crops 111 175]

``--crops 127 255`` gives the paper's template and search sizes; the default is the tracking
chapter's CPU version. ``--siamrpn-width 0`` times association alone.
"""
import argparse
import time

import motmetrics as mm
import numpy as np
import torch

from thesislib import models
from thesislib.metrics import clear_mot
from thesislib.ops.boxes import box_iou_xywh
from thesislib.tracking import MultiTracker, SiamRPNTracker


def moving_boxes(rng, n_frames, n_objects, image_size=(375, 1242)):
    """``[n_frames, n_objects, 4]`` x1, y1, x2, y2 boxes on straight lines."""
    h, w = image_size
    start = rng.uniform([0, h / 3], [w - 80, h - 60], (n_objects, 2))
    velocity = rng.normal(0, 2, (n_objects, 2))
    size = rng.uniform(20, 70, (n_objects, 2))
    t = np.arange(n_frames)[:, None, None]
    top_left = start[None] + velocity[None] * t
    return np.concatenate([top_left, top_left + size[None]], axis=2)


def tracker_fps(n_objects, n_frames, siamrpn_width, crops=(111, 175)):
    rng = np.random.default_rng(0)
    boxes = moving_boxes(rng, n_frames, n_objects)
    images = rng.integers(0, 255, (n_frames, 375, 1242, 3), dtype=np.uint8)
    out = {}
    factories = {"association only": None}
    if siamrpn_width:
        model = models.create("siamrpn-alexnet", width=siamrpn_width, template_size=crops[0],
                              search_size=crops[1]).eval()
        factories[f"+ SiamRPN (width {siamrpn_width}, {crops[0]}/{crops[1]})"] = lambda: SiamRPNTracker(model)
    for name, factory in factories.items():
        frames = iter(boxes)
        tracker = MultiTracker(lambda image: (next(frames) + rng.normal(0, 1, (n_objects, 4)), np.ones(n_objects)),
                               tracker_factory=factory)
        t0 = time.perf_counter()
        with torch.inference_mode():
            for image in images:
                tracker.update(image)
        out[name] = n_frames / (time.perf_counter() - t0)
    return out


def as_mot(boxes, id_offset=0):
    f, k = np.meshgrid(np.arange(boxes.shape[0]), np.arange(boxes.shape[1]), indexing="ij")
    xywh = np.c_[boxes.reshape(-1, 4)[:, :2], boxes.reshape(-1, 4)[:, 2:] - boxes.reshape(-1, 4)[:, :2]]
    return np.c_[f.ravel() + 1, k.ravel() + 1 + id_offset, xywh]


def metric_seconds(n_frames=1000, n_objects=50):
    rng = np.random.default_rng(1)
    boxes = moving_boxes(rng, n_frames, n_objects)
    gt = as_mot(boxes)
    hyp = as_mot(boxes + rng.normal(0, 3, boxes.shape), id_offset=100)
    hyp = hyp[rng.random(len(hyp)) > 0.1]
    t0 = time.perf_counter()
    ours = clear_mot(gt, hyp)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    acc = mm.MOTAccumulator()
    for f in range(1, n_frames + 1):
        a, b = gt[gt[:, 0] == f], hyp[hyp[:, 0] == f]
        dist = 1 - box_iou_xywh(a[:, 2:6], b[:, 2:6])
        acc.update(a[:, 1], b[:, 1], np.where(dist > 0.5, np.nan, dist), frameid=f)
    theirs = mm.metrics.create().compute(acc, metrics=["mota"], name="x").iloc[0]["mota"]
    t_theirs = time.perf_counter() - t0
    return t_ours, t_theirs, ours["MOTA"], theirs


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--siamrpn-width", type=float, default=0.25)
    parser.add_argument("--crops", type=int, nargs=2, default=[111, 175], metavar=("TEMPLATE", "SEARCH"))
    args = parser.parse_args()
    torch.set_num_threads(2)
    for n in (10, 50):
        for name, fps in tracker_fps(n, args.frames, args.siamrpn_width, tuple(args.crops)).items():
            print(f"MultiTracker, {n:2d} vehicles, {name:<36}: {fps:8.1f} frames/s")
    t_ours, t_theirs, mota_ours, mota_theirs = metric_seconds()
    print(f"clear_mot, 1000 frames x 50 objects: {t_ours:.2f} s (MOTA {mota_ours:.6f}); "
          f"py-motmetrics (with its MOTA/MOTP/... summary): {t_theirs:.2f} s (MOTA {mota_theirs:.6f})")


if __name__ == "__main__":
    main()
