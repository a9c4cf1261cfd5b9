"""Vehicle distance errors (thesis §3.2.3, Eq. 3.39 and 3.41; Tables 4.9, 4.10, 5.6–5.10).

The thesis scores its ranging models by the RMSE of the estimated distances, overall and for
vehicles 0–10 m, 10–20 m and beyond 20 m away (Table 4.10). Two functions:

* :func:`distance_rmse` on already matched pairs: RMSE (Eq. 3.41), MAE, mean relative error
  (AbsRel, Eq. 3.39) and the count, overall and per bin. A pair falls in the bin of its
  **true** distance; bins are closed on the left, ``[low, high)``, so 10.0 m is in 10–20 m.
* :func:`distance_report` on detector output: it first matches detections to ground truth,
  then scores the matched pairs, and counts the missed vehicles and the false detections
  that Tables 5.7–5.10 show to dominate the per-scene error. Matching is COCO's greedy
  rule (``ops.boxes.greedy_match``): per image and class, detections in descending score order each take the unmatched
  ground-truth box of highest IoU, if that IoU is at least ``iou_threshold``; one ground
  truth per detection and one detection per ground truth.

Pairs whose true distance is not finite (a box without a distance label) are matched but not
scored; their number is reported as ``unscored``.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from thesislib.ops.boxes import box_iou_pairwise, greedy_match

__all__ = ["THESIS_BINS", "distance_report", "distance_rmse", "match_detections"]

#: The thesis' distance categories (Table 4.10): 0–10 m, 10–20 m, > 20 m.
THESIS_BINS = (0.0, 10.0, 20.0, math.inf)


def _errors(gt: np.ndarray, pred: np.ndarray) -> dict:
    if len(gt) == 0:
        return dict(rmse=math.nan, mae=math.nan, rel=math.nan, count=0)
    error = pred - gt
    return dict(rmse=float(np.sqrt(np.mean(error ** 2))), mae=float(np.mean(np.abs(error))),
                rel=float(np.mean(np.abs(error) / gt)), count=int(len(gt)))


def distance_rmse(gt, pred, bins: Sequence[float] = THESIS_BINS) -> dict:
    """Distance errors of matched pairs, overall and per true-distance bin (Eq. 3.39, 3.41).

    Args:
        gt: ``[N]`` true distances, metres, > 0.
        pred: ``[N]`` estimated distances, metres.
        bins: increasing bin edges; bin ``b`` holds pairs with ``bins[b] <= gt < bins[b + 1]``.

    Returns:
        ``{"rmse", "mae", "rel", "count", "per_bin": [{"low", "high", "rmse", "mae", "rel",
        "count"}, ...]}``; an empty set gives NaN errors and count 0. Pairs whose true distance
        lies outside every bin count overall but in no bin.

    Raises:
        ValueError: shapes differ, a value is not finite, a true distance is not positive, or
            the bins do not increase.
    """
    gt = np.asarray(gt.detach().cpu() if isinstance(gt, torch.Tensor) else gt, dtype=np.float64).reshape(-1)
    pred = np.asarray(pred.detach().cpu() if isinstance(pred, torch.Tensor) else pred, dtype=np.float64).reshape(-1)
    edges = np.asarray(bins, dtype=np.float64)
    if gt.shape != pred.shape:
        raise ValueError(f"gt and pred must have the same length, got {len(gt)} and {len(pred)}")
    if not (np.isfinite(gt).all() and np.isfinite(pred).all()):
        raise ValueError("distances must be finite; drop pairs without a true distance first")
    if (gt <= 0).any():
        raise ValueError("true distances must be > 0 metres")
    if len(edges) < 2 or (np.diff(edges) <= 0).any():
        raise ValueError(f"bins must be at least two increasing edges, got {tuple(bins)}")
    out = _errors(gt, pred)
    out["per_bin"] = []
    for low, high in zip(edges[:-1], edges[1:]):
        inside = (gt >= low) & (gt < high)
        out["per_bin"].append(dict(low=float(low), high=float(high), **_errors(gt[inside], pred[inside])))
    return out


def match_detections(prediction: dict, target: dict, iou_threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching of one image's detections to its ground truth (the module docstring).

    Args:
        prediction: ``boxes`` ``[D, 4]`` xyxy, ``scores`` ``[D]``, ``labels`` ``[D]``.
        target: ``boxes`` ``[G, 4]``, ``labels`` ``[G]``.

    Returns:
        ``(detection_index, gt_index)``, two ``[P]`` int arrays of the matched pairs.
    """
    boxes, gt_boxes = torch.as_tensor(prediction["boxes"]).float(), torch.as_tensor(target["boxes"]).float()
    if len(boxes) == 0 or len(gt_boxes) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    labels, gt_labels = torch.as_tensor(prediction["labels"]), torch.as_tensor(target["labels"])
    iou = box_iou_pairwise(boxes, gt_boxes)  # [D, G]
    iou[labels[:, None] != gt_labels[None]] = -1.0  # a detection only matches its own class
    order = torch.argsort(torch.as_tensor(prediction["scores"]).float(), descending=True, stable=True)
    matched = greedy_match(iou[order], iou_threshold)  # [D], detections in score order
    hit = matched >= 0
    return order[hit].numpy().astype(np.int64), matched[hit].numpy().astype(np.int64)


def distance_report(predictions: Sequence[dict], targets: Sequence[dict], iou_threshold: float = 0.5,
                    bins: Sequence[float] = THESIS_BINS, score_threshold: float = 0.0) -> dict:
    """Match detections to ground truth per image, then score the distances of the matches.

    Args:
        predictions: per image ``boxes``, ``scores``, ``labels``, ``distances`` ``[D]`` metres
            (``tasks.distance.predict``'s output).
        targets: per image ``boxes``, ``labels``, ``distances`` ``[G]`` (NaN: no distance).
        iou_threshold: a match needs IoU >= this (0.5).
        bins: as :func:`distance_rmse`.
        score_threshold: detections scoring at or below it are ignored (use the operating
            point of the pictures, e.g. 0.25; the default keeps everything).

    Returns:
        :func:`distance_rmse`'s dict plus ``matched`` (pairs), ``unscored`` (matched pairs
        without a true distance), ``missed`` (ground truth left unmatched), ``false``
        (detections left unmatched), ``num_gt``, ``num_detections`` and ``pairs``, a
        ``[P, 2]`` array of (true, estimated) distances of the scored pairs.
    """
    if len(predictions) != len(targets):
        raise ValueError(f"{len(predictions)} predictions for {len(targets)} targets")
    true, est = [], []
    matched = missed = false = num_gt = num_det = 0
    for prediction, target in zip(predictions, targets):
        keep = torch.as_tensor(prediction["scores"]) > score_threshold
        prediction = {k: torch.as_tensor(prediction[k])[keep] for k in ("boxes", "scores", "labels", "distances")}
        det, gt = match_detections(prediction, target, iou_threshold)
        n_gt, n_det = len(target["boxes"]), len(prediction["boxes"])
        matched, missed, false = matched + len(det), missed + n_gt - len(gt), false + n_det - len(det)
        num_gt, num_det = num_gt + n_gt, num_det + n_det
        true.append(np.asarray(torch.as_tensor(target["distances"]).float(), np.float64)[gt])
        est.append(np.asarray(prediction["distances"].float(), np.float64)[det])
    true, est = np.concatenate(true) if true else np.zeros(0), np.concatenate(est) if est else np.zeros(0)
    scored = np.isfinite(true) & (true > 0)
    out = distance_rmse(true[scored], est[scored], bins)
    out.update(matched=matched, unscored=int((~scored).sum()), missed=missed, false=false, num_gt=num_gt,
               num_detections=num_det, pairs=np.stack([true[scored], est[scored]], 1))  # [P, 2]
    return out
