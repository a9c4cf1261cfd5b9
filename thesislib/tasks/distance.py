"""Vehicle distance glue (thesis §3.1.4, §4.1.4, §4.2.4, §5.2): train, predict, evaluate.

The learnt model is a YOLO detector whose prediction vector carries a distance (Fig. 3.10,
``models.create(name, distance=True)``), trained with the YOLO loss plus Eq. 3.35 on
``[M, 7]`` targets (``DetectionDataset(distance="z")``). It reuses the detection chapter's
``train_detector`` and loss function; what is new here is the prediction with distances,
the distance evaluation, and the classical reference the learnt model must beat:

**Pinhole baselines** (§2.10): the box-height and ground-contact estimates of
``thesislib.geometry`` (``d = f_y H / h`` and ``d = f_y h_cam / (y_2 - c_y)``), from the same
boxes as the network's, with the height prior fitted on the training frames.

**Two protocols.** The thesis' (Tables 4.9–5.10): detections above a confidence threshold,
matched to ground truth at IoU >= 0.5, scored on the matched pairs, misses and false alarms
counted beside (``metrics.distance_report``). It mixes detection and ranging: a detector
that finds few vehicles is scored on few. **Ranging at the ground-truth boxes** isolates the
distance output: for each true box, the mean distance of the anchors the loss trains for it
(:func:`distances_at_boxes`), against the pinhole estimates from the same true boxes. :func:`evaluate_distance` gives both.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from thesislib.data.detection import collate_detection
from thesislib.data.scene import CAMERA_HEIGHT
from thesislib.engine import TrainConfig
from thesislib.geometry import BASELINES, pinhole_distance
from thesislib.losses.yolo import YOLOLossConfig, build_targets
from thesislib.metrics.detection import mean_average_precision
from thesislib.metrics.distance import THESIS_BINS, distance_report, distance_rmse, match_detections
from thesislib.models.yolo_head import decode, decode_distance
from thesislib.ops.boxes import box_iou_pairwise, cxcywh_to_xyxy
from thesislib.tasks import detection as detection_task
from thesislib.tasks.detection import DetectorRun, train_detector

__all__ = ["THESIS_TABLE_4_9", "THESIS_TABLE_5_4", "THESIS_TABLE_5_6", "THESIS_TRAIN", "V7_LOSS", "V7_TRAIN",
           "DistanceEvaluation", "distances_at_boxes", "evaluate_distance", "per_object_rows", "predict",
           "thesis_average_check", "train_distance"]

#: Table 4.9: model -> distance RMSE (m) on the thesis' KITTI split.
THESIS_TABLE_4_9 = {"YOLOv5": 4.121, "YOLOv6": 4.483, "YOLOv7": 4.157, "YOLOv7-CBAM": 4.083,
                    "YOLOv7-CBAM-Transformer": 3.701, "Swin Transformer": 4.776}
#: Table 5.6 (Table 4.10 repeats its YOLOv7, -CBAM, -CBAM-Transformer rows): RMSE (m) for
#: 0–10 m, 10–20 m, > 20 m and their average.
THESIS_TABLE_5_6 = {"YOLOv7": (4.502, 4.357, 3.612, 4.157), "YOLOv7-SK": (4.790, 4.533, 4.574, 4.632),
                    "YOLOv7-CBAM": (4.499, 3.667, 4.083, 4.083), "YOLOv7-GAM": (4.621, 3.695, 4.527, 4.281),
                    "YOLOv7-CBAM-Transformer": (4.199, 3.021, 3.883, 3.872)}
#: Table 5.4 (KITTI; deploy forms, 640 x 640, 80 classes): model -> (Parameter in M, Flops in
#: G, Precision %, Recall %, mAP@0.5 %, mAP@0.5:0.95 %).
THESIS_TABLE_5_4 = {"yolov7": (36.9, 104.7, 94.8, 92.1, 96.9, 73.0), "yolov7x": (71.3, 189.9, 93.5, 91.3, 95.1, 70.5),
                    "yolov7-tiny": (6.2, 13.8, 84.3, 80.5, 87.3, 60.8)}

#: The thesis' setting (§4.1.4): 5000 iterations of batch 1 at learning rate 0.01. The
#: optimiser is not named; SGD with YOLOv7's momentum 0.937 and weight decay 5e-4 is what the
#: YOLOv7 code it trains uses (the Trainer keeps the rate constant: no warm-up, no schedule).
THESIS_TRAIN = TrainConfig(optimizer="sgd", lr=0.01, momentum=0.937, weight_decay=5e-4, batch_size=1,
                           max_steps=5000)
#: YOLOv7's own ``hyp.scratch.p5.yaml`` optimiser and batch, the alternative. Its 300 epochs
#: are ``300 * (len(train_set) // 16)`` steps: the caller sets ``max_steps`` (training length is
#: counted in steps everywhere, ``engine.TrainConfig``).
V7_TRAIN = TrainConfig(optimizer="sgd", lr=0.01, momentum=0.937, weight_decay=5e-4, batch_size=16)
#: YOLOv7's loss gains (``hyp.scratch.p5.yaml``: box 0.05, obj 0.7, cls 0.3); its OTA label
#: assignment is not re-implemented, the shape rule of ``losses.yolo`` assigns the targets.
V7_LOSS = YOLOLossConfig(box=0.05, obj=0.7, cls=0.3)


def train_distance(name: str, train_set: Dataset, config: TrainConfig, loss_cfg: YOLOLossConfig = YOLOLossConfig(),
                   num_classes: int = 1, distance_per_class: bool = False, max_distance: float = 100.0,
                   **model_overrides) -> DetectorRun:
    """``tasks.detection.train_detector`` with the distance output switched on (Fig. 3.10).

    ``train_set`` must give distances (``DetectionDataset(distance="z")``), so the loss adds
    Eq. 3.35 with gain ``loss_cfg.distance``, on metres or on ``d / max_distance`` as
    ``loss_cfg.distance_term`` says (``losses.yolo``; the default, ``"normalised"``, departs
    from the thesis); ``history`` logs ``box``, ``obj``, ``cls`` and ``distance``.
    """
    return train_detector(name, train_set, config, loss_cfg=loss_cfg, num_classes=num_classes, distance=True,
                          distance_per_class=distance_per_class, max_distance=max_distance, **model_overrides)


@torch.no_grad()
def predict(model, images: torch.Tensor, conf_threshold: float = 0.25, iou_threshold: float = 0.6,
            max_det: int = 300) -> list[dict[str, torch.Tensor]]:
    """Detections with distances per image: ``boxes`` xyxy, ``scores``, ``labels``,
    ``distances`` (metres; for a class-aware head, the distance of the detection's class)."""
    return detection_task.predict(model, images, conf_threshold, iou_threshold, max_det)


@torch.no_grad()
def distances_at_boxes(model, images: torch.Tensor, boxes: list[torch.Tensor],
                       labels: list[torch.Tensor] | None = None) -> list[torch.Tensor]:
    """The model's distance for given boxes (ranging at the ground truth, the module docstring).

    Each box reads the anchors that the YOLO loss assigns to it (``losses.yolo.build_targets``:
    the shape rule on every level, the centre cell and its two nearest neighbours), i.e. the
    predictions that Eq. 3.35 trains for it, and averages their decoded distances, as the loss
    averages their errors. A box that no anchor matches reads the prediction whose decoded box
    overlaps it most.

    Args:
        images: ``[B, 3, H, W]``.
        boxes: per image ``[G, 4]`` xyxy pixels.
        labels: per image ``[G]`` classes (a class-aware head reads that class's distance).

    Returns:
        per image ``[G]`` metres.
    """
    was_training = model.training
    model.eval()
    try:
        outputs = model(images)  # per level [B, A, H, W, 5 + C + D]
    finally:
        model.train(was_training)
    head = model.detect
    C, D = head.num_classes, head.num_distance
    labels = labels if labels is not None else [torch.zeros(len(b), dtype=torch.long) for b in boxes]
    targets = torch.cat([torch.cat([torch.full((len(b), 1), float(i)), l[:, None].float(), b.float().cpu()], 1)
                         for i, (b, l) in enumerate(zip(boxes, labels))])  # [M, 6]
    total, count = torch.zeros(len(targets)), torch.zeros(len(targets))
    levels = build_targets([o.shape[2:4] for o in outputs], targets, head.anchors.cpu(), head.strides)
    for out, level in zip(outputs, levels):
        p = out.float().cpu()[level.image, level.anchor, level.gy, level.gx]  # [P, 5 + C + D]
        column = level.label if D > 1 else torch.zeros_like(level.label)
        d = decode_distance(p[:, 5 + C:], head.max_distance).gather(1, column[:, None]).squeeze(1)  # [P]
        total.index_add_(0, level.target, d)
        count.index_add_(0, level.target, torch.ones_like(d))
    estimate = total / count.clamp(min=1)  # [M]
    if (count == 0).any():
        decoded = decode(outputs, head.anchors, head.strides, D, head.max_distance).float().cpu()  # [B, N, no]
        for m in (count == 0).nonzero().flatten().tolist():
            b = int(targets[m, 0])
            best = int(box_iou_pairwise(targets[m:m + 1, 2:6], cxcywh_to_xyxy(decoded[b, :, :4])).argmax())
            estimate[m] = decoded[b, best, 5 + C + (int(targets[m, 1]) if D > 1 else 0)]
    return list(estimate.split([len(b) for b in boxes]))


@dataclass
class DistanceEvaluation:
    """What :func:`evaluate_distance` measures on one dataset.

    Attributes:
        model: ``metrics.distance_report`` of the learnt distances.
        baselines: the same report for each pinhole baseline on the same detections (so on
            the same matched pairs: matching does not depend on distances).
        detection: ``metrics.mean_average_precision`` of the boxes (conf 0.001, as COCO).
        ranging: ranging at the ground-truth boxes: ``metrics.distance_rmse`` (plus ``pairs``
            ``[P, 2]`` true, estimated) for ``"learnt"``, ``"pinhole_height"`` and
            ``"pinhole_ground"``, all on the same true boxes with a distance.
        predictions, targets: per image, at ``conf_threshold``, for tables and pictures;
            ``predictions[i]["pinhole_<method>"]`` holds the baselines' distances.
    """

    model: dict
    baselines: dict[str, dict]
    detection: dict
    ranging: dict[str, dict]
    predictions: list[dict]
    targets: list[dict]


def evaluate_distance(model, dataset: Dataset, conf_threshold: float = 0.25, iou_threshold: float = 0.5,
                      bins: Sequence[float] = THESIS_BINS, height_prior: float = 1.53,
                      camera_height: float = CAMERA_HEIGHT, batch_size: int = 8, device: str = "cpu"
                      ) -> DistanceEvaluation:
    """Detect with distances over a ``DetectionDataset(distance=...)``; score them beside the
    pinhole baselines (matched at IoU >= ``iou_threshold``, detections above ``conf_threshold``)."""
    max_distance = model.detect.max_distance
    predictions, low_conf, targets = [], [], []
    at_boxes: dict[str, list] = {k: [] for k in ("true", "learnt") + tuple(f"pinhole_{m}" for m in BASELINES)}
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate_detection):
        images = batch["image"].to(device)
        ok = [torch.isfinite(d) & (d > 0) for d in batch["distances"]]
        learnt = distances_at_boxes(model, images, [b[k].to(device) for b, k in zip(batch["boxes"], ok)],
                                    [l[k] for l, k in zip(batch["labels"], ok)])
        for b, d, k, est, camera in zip(batch["boxes"], batch["distances"], ok, learnt, batch["camera"]):
            at_boxes["true"].append(d[k])
            at_boxes["learnt"].append(est.float().cpu())
            for m in BASELINES:
                at_boxes[f"pinhole_{m}"].append(pinhole_distance(b[k], camera, m, height_prior, camera_height,
                                                                 max_distance))
        low_conf += predict(model, images, conf_threshold=0.001, iou_threshold=0.6)
        for p, camera in zip(predict(model, images, conf_threshold, iou_threshold=0.6), batch["camera"]):
            for method in BASELINES:
                p[f"pinhole_{method}"] = pinhole_distance(p["boxes"], camera, method, height_prior, camera_height,
                                                          max_distance)
            predictions.append(p)
        targets += [dict(boxes=b, labels=l, distances=d, name=n)
                    for b, l, d, n in zip(batch["boxes"], batch["labels"], batch["distances"], batch["name"])]
    report = distance_report(predictions, targets, iou_threshold, bins)
    baselines = {m: distance_report([dict(p, distances=p[f"pinhole_{m}"]) for p in predictions], targets,
                                    iou_threshold, bins) for m in BASELINES}
    detection = mean_average_precision(low_conf, [dict(boxes=t["boxes"], labels=t["labels"]) for t in targets])
    true = torch.cat(at_boxes.pop("true"))
    ranging = {}
    for key, values in at_boxes.items():
        estimate = torch.cat(values)
        ranging[key] = distance_rmse(true, estimate, bins) | {"pairs": torch.stack([true, estimate], 1).numpy()}
    return DistanceEvaluation(report, baselines, detection, ranging, predictions, targets)


def per_object_rows(prediction: dict, target: dict, iou_threshold: float = 0.5,
                    keys: Sequence[str] = ("distances", "pinhole_height"), at_boxes: dict | None = None) -> list[dict]:
    """One scene's per-object table (Tables 5.7–5.10): one row per ground-truth vehicle,
    nearest first, with ``true`` and each ``keys``' estimate of the matched detection (None:
    missed) and each ``at_boxes`` column (name -> ``[G]`` estimates at the true boxes), then one
    row per false detection (``true`` None)."""
    det, gt = match_detections(prediction, target, iou_threshold)
    found = dict(zip(gt.tolist(), det.tolist()))
    at_boxes = at_boxes or {}
    rows = []
    for g in np.argsort(np.asarray(target["distances"], np.float64), kind="stable").tolist():
        d = found.get(g)
        rows.append(dict(true=float(target["distances"][g]), **{k: float(v[g]) for k, v in at_boxes.items()},
                         **{k: None if d is None else float(prediction[k][d]) for k in keys}))
    for d in sorted(set(range(len(prediction["boxes"]))) - set(det.tolist())):
        rows.append(dict(true=None, **{k: None for k in at_boxes}, **{k: float(prediction[k][d]) for k in keys}))
    return rows


def thesis_average_check(decimals: int = 3) -> list[dict]:
    """Per Table 5.6 row: the mean of its three range columns (0-10 m, 10-20 m, > 20 m) beside
    its ``Average`` column and Table 4.9's ``RMSE`` for the same model (``None`` where Table
    4.9 has no such row), with ``agrees`` whether all equal after rounding to ``decimals``."""
    rows = []
    for name, (*bins, average) in THESIS_TABLE_5_6.items():
        mean = round(sum(bins) / len(bins), decimals)
        table_4_9 = THESIS_TABLE_4_9.get(name)
        rows.append(dict(name=name, bins_mean=mean, average_5_6=average, table_4_9=table_4_9,
                         agrees=mean == average and table_4_9 in (None, mean)))
    return rows
