"""Detection metrics: COCO-style mAP@0.5 and mAP@0.5:0.95 (Table 4.7), P/R curves, throughput.

``mean_average_precision`` follows COCO's evaluation (Lin et al. 2014; pycocotools'
``COCOeval`` with the "all" area range and 100 detections per image and class):

1. per image and class, detections sorted by score (ties keep their input order) and the
   100 best kept;
2. at each IoU threshold, greedy matching in score order (``ops.boxes.greedy_match``, IoU
   ``ops.boxes.box_iou`` in float64): a detection takes the unmatched ground truth with the
   highest IoU, if that IoU >= the threshold (a true positive), else it is a false positive;
3. per class, all images' detections in score order give cumulative precision and recall;
   precision is made non-increasing from the right and read at 101 recall points
   0, 0.01, ..., 1 (0 where recall is never reached); AP is their mean;
4. mAP is the mean AP over the classes that have ground truth (a class that only appears in
   predictions is ignored, as COCO does) and, for mAP@0.5:0.95, over the thresholds.

It agrees with pycocotools through torchmetrics to 1e-3 (tests/test_detection_metrics.py).
"""
from __future__ import annotations

import copy
import time
from typing import Sequence

import numpy as np
import torch

from thesislib.ops.boxes import box_iou_pairwise, greedy_match

__all__ = ["COCO_IOU_THRESHOLDS", "images_per_second", "mean_average_precision"]

COCO_IOU_THRESHOLDS = np.linspace(0.5, 0.95, 10)
RECALL_POINTS = np.linspace(0.0, 1.0, 101)


def _array(x, name: str, dtype) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _checked(items: Sequence[dict], name: str, with_scores: bool) -> list[dict]:
    """Per-image numpy dicts; ``ValueError`` for NaN, x2 < x1, or mismatched lengths."""
    out = []
    for i, item in enumerate(items):
        boxes = _array(item["boxes"], name, np.float64).reshape(-1, 4)
        labels = _array(item["labels"], name, np.int64).reshape(-1)
        scores = _array(item["scores"], name, np.float64).reshape(-1) if with_scores else None
        if not np.isfinite(boxes).all() or (with_scores and not np.isfinite(scores).all()):
            raise ValueError(f"{name}[{i}] contains NaN or inf")
        if ((boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])).any():
            raise ValueError(f"{name}[{i}] has boxes with x2 < x1 or y2 < y1 (expected x1, y1, x2, y2)")
        if len(labels) != len(boxes) or (with_scores and len(scores) != len(boxes)):
            raise ValueError(f"{name}[{i}]: boxes, labels (and scores) differ in length")
        out.append(dict(boxes=boxes, labels=labels, scores=scores))
    return out


def _true_positives(detections: np.ndarray, truth: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``[T, D]`` true-positive flags of ``detections`` ``[D, 4]`` (in score order) against
    ``truth`` ``[G, 4]``: the exact IoU in float64 (``eps=0``), greedy matching per threshold."""
    iou = box_iou_pairwise(torch.from_numpy(detections), torch.from_numpy(truth), eps=0.0)  # [D, G]
    return (greedy_match(iou, torch.from_numpy(thresholds)) >= 0).numpy()


def _precision_at_recall(tp: np.ndarray, num_gt: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """101-point interpolated precision ``[R]``, raw precision and recall curves for one threshold."""
    tps, fps = np.cumsum(tp), np.cumsum(~tp)
    recall = tps / num_gt
    precision = tps / np.maximum(tps + fps, np.finfo(np.float64).eps)
    envelope = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
    index = np.searchsorted(recall, RECALL_POINTS, side="left")
    interpolated = np.zeros(len(RECALL_POINTS))
    valid = index < len(envelope)
    interpolated[valid] = envelope[index[valid]]
    return interpolated, precision, recall


def mean_average_precision(predictions: Sequence[dict], targets: Sequence[dict],
                           iou_thresholds: Sequence[float] = COCO_IOU_THRESHOLDS,
                           max_detections: int = 100) -> dict:
    """COCO mAP over a dataset (steps in the module docstring).

    Args:
        predictions: per image a dict ``boxes`` ``[D, 4]`` xyxy, ``scores`` ``[D]``,
            ``labels`` ``[D]`` (tensors or arrays; an image may have none).
        targets: per image a dict ``boxes`` ``[G, 4]``, ``labels`` ``[G]`` (may be empty).
            Boxes are compared as given: boxes partly outside the image are not clipped.
        iou_thresholds: the first one must be 0.5 for ``map50``.
        max_detections: per image and class, best scores first.

    Returns:
        ``map50``, ``map50_95`` (mean over ``iou_thresholds``), ``per_class`` ``{label: AP
        over the thresholds}``, ``precision`` and ``recall`` at IoU 0.5 at the score
        threshold of the best F1, averaged over classes, and ``pr_curves`` ``{label:
        (recall [101], interpolated precision [101])}`` at IoU 0.5. With no ground truth in
        any image the metrics are NaN (there is nothing to recall).

    Raises:
        ValueError: lengths differ, a box has x2 < x1 or y2 < y1, or a value is NaN/inf.
    """
    if len(predictions) != len(targets):
        raise ValueError(f"{len(predictions)} prediction entries for {len(targets)} images")
    thresholds = np.asarray(iou_thresholds, dtype=np.float64)
    preds, gts = _checked(predictions, "predictions", True), _checked(targets, "targets", False)
    classes = sorted(set(np.concatenate([g["labels"] for g in gts]).tolist()) if gts else [])
    per_class, pr_curves, best_p, best_r, ap_grid = {}, {}, [], [], []
    for label in classes:
        scores, flags, num_gt = [], [], 0
        for pred, gt in zip(preds, gts):
            g = gt["boxes"][gt["labels"] == label]
            mine = pred["labels"] == label
            order = np.argsort(-pred["scores"][mine], kind="mergesort")[:max_detections]
            d, s = pred["boxes"][mine][order], pred["scores"][mine][order]
            num_gt += len(g)
            scores.append(s)
            flags.append(_true_positives(d, g, thresholds))
        order = np.argsort(-np.concatenate(scores), kind="mergesort")
        tp = np.concatenate(flags, axis=1)[:, order]  # [T, D_all] in global score order
        curves = [_precision_at_recall(row, num_gt) for row in tp]
        ap = np.array([c[0].mean() for c in curves])  # [T]
        ap_grid.append(ap)
        per_class[int(label)] = float(ap.mean())
        pr_curves[int(label)] = (RECALL_POINTS.copy(), curves[0][0])
        precision, recall = curves[0][1], curves[0][2]
        f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-16)
        best = int(f1.argmax()) if len(f1) else None
        best_p.append(precision[best] if best is not None else 0.0)
        best_r.append(recall[best] if best is not None else 0.0)
    if not classes:
        nan = float("nan")
        return dict(map50=nan, map50_95=nan, per_class={}, precision=nan, recall=nan, pr_curves={})
    grid = np.stack(ap_grid)  # [K, T]
    return dict(map50=float(grid[:, 0].mean()), map50_95=float(grid.mean()), per_class=per_class,
                precision=float(np.mean(best_p)), recall=float(np.mean(best_r)), pr_curves=pr_curves)


def images_per_second(model: torch.nn.Module, image_size: tuple[int, int], batch_size: int = 1,
                      iterations: int = 10, warmup: int = 2, device: str = "cpu", fuse: bool = True) -> float:
    """Throughput of the forward pass (the FPS column of Table 4.7) on random input.

    A copy of the model is put in eval mode (and fused if it has ``fuse()``); the timed
    loop runs under ``torch.inference_mode`` after ``warmup`` untimed calls. Post-processing
    (NMS) is not included. The figure depends on the machine: compare models measured in
    the same run only.
    """
    net = copy.deepcopy(model).to(device).eval()
    if fuse and hasattr(net, "fuse"):
        net.fuse()
    x = torch.randn(batch_size, 3, *image_size, device=device)
    with torch.inference_mode():
        for _ in range(warmup):
            net(x)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(iterations):
            net(x)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
    return batch_size * iterations / (time.perf_counter() - start)
