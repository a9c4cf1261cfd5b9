"""Vehicle detection glue (thesis §4.1.3, §4.2.3): loss for the Trainer, prediction, evaluation.

The notebook, the CLI (``python -m thesislib detect ...``) and the study
(``tasks.detection_ablation``) all call these functions, so a number in the book comes from
the same code as a full-scale run.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.utils.data import DataLoader, Dataset

from thesislib import models
from thesislib.data.detection import collate_detection
from thesislib.engine import TrainConfig, Trainer
from thesislib.losses.yolo import YOLOLoss, YOLOLossConfig
from thesislib.metrics.detection import mean_average_precision
from thesislib.ops.boxes import non_max_suppression

__all__ = ["THESIS_TRAIN", "V5_TRAIN", "DetectorRun", "evaluate_detector", "make_loss_fn", "predict",
           "train_detector"]

#: The thesis' training settings (§4.1.3): Adam, lr 1e-4, beta2 0.999, batch 16, 150 epochs
#: (``max_steps`` is set from the dataset size by the caller). §4.1.3 says only that beta1 was
#: "adjusted"; 0.937 is our choice, YOLOv5 v5.0's momentum (``hyp.scratch.yaml``).
THESIS_TRAIN = TrainConfig(optimizer="adam", lr=1e-4, betas=(0.937, 0.999), batch_size=16)
#: YOLOv5 v5.0's ``hyp.scratch.yaml`` optimiser, as the alternative: SGD lr 0.01, momentum
#: 0.937, weight decay 5e-4 (here on all parameters and without the warm-up and the
#: one-cycle schedule of the reference, which the Trainer's constant rate does not have).
V5_TRAIN = TrainConfig(optimizer="sgd", lr=0.01, momentum=0.937, weight_decay=5e-4, batch_size=16)


def make_loss_fn(model, cfg: YOLOLossConfig = YOLOLossConfig(), amp: bool = False, channels_last: bool = False):
    """``loss_fn(model, batch) -> (loss, {"box", "obj", "cls"})`` for ``engine.Trainer``.

    ``amp`` runs the forward pass under bfloat16 autocast (no gradient scaler needed) and the
    loss in float32; ``channels_last`` feeds NHWC images (faster convolutions on GPUs).
    """
    criterion = YOLOLoss.for_model(model, cfg)

    def loss_fn(net, batch):
        images = batch["image"]
        if channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        with torch.autocast(images.device.type, dtype=torch.bfloat16, enabled=amp):
            outputs = net(images)
        return criterion([o.float() for o in outputs], batch["targets"])

    return loss_fn


@torch.no_grad()
def predict(model, images: torch.Tensor, conf_threshold: float = 0.001, iou_threshold: float = 0.6,
            max_det: int = 300) -> list[dict[str, torch.Tensor]]:
    """Detections per image (``boxes`` xyxy, ``scores``, ``labels``, and ``distances`` in metres
    when the head predicts them, chapter 4) for ``[B, 3, H, W]`` images.

    Defaults are YOLOv5's evaluation settings; for pictures use e.g. ``conf_threshold=0.25``.
    """
    was_training = model.training
    model.eval()
    try:
        return non_max_suppression(model.decode(model(images)), conf_threshold, iou_threshold, max_det,
                                   num_classes=model.detect.num_classes)
    finally:
        model.train(was_training)


def evaluate_detector(model, dataset: Dataset, batch_size: int = 8, conf_threshold: float = 0.001,
                      iou_threshold: float = 0.6, device: str = "cpu") -> dict:
    """``metrics.mean_average_precision`` of ``model`` over a ``DetectionDataset``."""
    predictions, targets = [], []
    for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate_detection):
        predictions += predict(model, batch["image"].to(device), conf_threshold, iou_threshold)
        targets += [dict(boxes=b, labels=l) for b, l in zip(batch["boxes"], batch["labels"])]
    return mean_average_precision(predictions, targets)


@dataclass
class DetectorRun:
    """A trained detector and its training history (one dict per logged step)."""

    name: str
    model: torch.nn.Module
    history: list[dict]


def train_detector(name: str, train_set: Dataset, config: TrainConfig, val_set: Dataset | None = None,
                   loss_cfg: YOLOLossConfig = YOLOLossConfig(), num_classes: int = 1,
                   amp: bool = False, channels_last: bool = False, **model_overrides) -> DetectorRun:
    """Build ``models.create(name, num_classes=...)`` and train it with ``engine.Trainer``.

    With ``val_set``, every evaluation (``config.eval_every`` and at the end) logs
    ``eval_map50``, ``eval_map50_95``, ``eval_precision`` and ``eval_recall`` (Fig. 4.10).
    """
    torch.manual_seed(config.seed)  # the weights' initialisation depends on the run's seed only
    model = models.create(name, num_classes=num_classes, **model_overrides)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)

    def eval_fn(net):
        out = evaluate_detector(net, val_set, device=config.device)
        return {k: out[k] for k in ("map50", "map50_95", "precision", "recall")}

    trainer = Trainer(model, config, train_set, make_loss_fn(model, loss_cfg, amp, channels_last),
                      eval_fn=eval_fn if val_set is not None else None,
                      collate_fn=collate_detection, model_name=name,
                      model_config=models.config_dict(model))
    history = trainer.fit()
    return DetectorRun(name, model, history)
