"""Chapter 1's task glue: the loss of each model, training through the engine, streamed
evaluation, and the multi-seed study behind the chapter's tables (thesis §4.2.1, §5.4).

Capsule networks (``segcaps-pa`` and its ablations, ``capvec-vs``, ``capvec-dr``) train with the margin loss
on their class-capsule lengths (Eq. 2.10); U-Net and SegNet with pixel-wise softmax
cross-entropy (§4.2.1). The thesis' optimiser is Adadelta with learning rate 1 and batch 1
(Table 4.1); the book's short CPU runs use Adam with small batches (:class:`SegmentationStudy`).
The study's results file is a ``thesislib.study`` report (study ``"segmentation"``), read back
with ``study.load(path, study="segmentation")`` and summarised by :func:`summarize`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset

from thesislib import models, study, utils
from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES
from thesislib.data.segmentation import synthroad_segmentation_splits
from thesislib.engine import TrainConfig, Trainer
from thesislib.losses.segmentation import margin_loss, pixel_cross_entropy
from thesislib.metrics.segmentation import StreamingConfusion
from thesislib.models.capsules import CapsuleSegNet

__all__ = ["MODELS", "STUDY", "THESIS_TABLE_4_2_4_3", "THESIS_TABLE_4_4", "THESIS_TABLE_5_11", "SegmentationStudy",
           "evaluate", "loss_fn", "model_loss", "predict", "run_study", "summarize", "train"]

#: The study's name in its results file (``study.load(path, study=STUDY)``).
STUDY = "segmentation"
#: The models of Tables 4.2–4.3 in the tables' order, with two ablations between CapVec-VS
#: and the thesis' model so that each step from one to the next changes one thing
#: (coordinates, then the representation, then the vote form; ``thesislib.models.capsules``).
MODELS = ("segnet", "unet", "capvec-dr", "capvec-vs", "capvec-vs-coord", "segcaps-pa-linear", "segcaps-pa")
NUM_CLASSES = len(SEMANTIC_CLASSES)


#: Tables 4.2 and 4.3 (the thesis' Auckland data, 30,000 iterations): per-class IoU and the
#: "Mean IoU" column in per cent, re-keyed from the tables' column order (Vehicle, Road,
#: Sky, Building, TrafficSign, Tree) to :data:`SEMANTIC_CLASSES` plus ``"miou"``. SegNet and
#: U-Net are Table 4.2's rows, CapVec-DR/-VS Table 4.3's; "Ours" is in both, identical.
THESIS_TABLE_4_2_4_3 = {
    name: dict(zip(SEMANTIC_CLASSES + ("miou",), (vehicle, sky, tree, building, road, sign, miou)))
    for name, (vehicle, road, sky, building, sign, tree, miou) in {
        "segnet": (28.98, 64.5, 82.87, 84.81, 27.52, 74.57, 60.54),
        "unet": (40.23, 77.28, 95.98, 96.67, 48.63, 86.28, 74.18),
        "capvec-dr": (36.52, 77.64, 94.18, 94.29, 47.31, 84.17, 72.35),
        "capvec-vs": (37.9, 79.17, 95.25, 95.75, 48.89, 84.24, 73.53),
        "segcaps-pa": (39.26, 79.67, 96.06, 96.82, 49.56, 86.31, 74.61)}.items()}
#: Table 5.11: mIoU (per cent) at 512 × 512 and 1024 × 1024 ("Ours" = ``segcaps-pa``).
THESIS_TABLE_5_11 = {"segnet": {512: 58.73, 1024: 60.54}, "unet": {512: 69.25, 1024: 74.18},
                     "segcaps-pa": {512: 71.83, 1024: 74.61}}
#: Table 4.4: mIoU (per cent) per dataset and model, as printed ("Our dataset" has no row
#: for the thesis' own model in the table; its Table 4.2 gives 74.61).
THESIS_TABLE_4_4 = {"Cityscapes": {"bisenetv2": 72.62, "dfanet": 70.32, "segcaps-pa": 75.81},
                    "CamVid": {"bisenetv2": 68.79, "dfanet": 64.75, "segcaps-pa": 69.24},
                    "Our dataset": {"bisenetv2": 71.98, "dfanet": 74.21}}


def model_loss(model: nn.Module, scores: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The thesis' loss for ``model``: margin loss (Eq. 2.10) for capsule networks, whose
    scores are capsule lengths, pixel-wise softmax cross-entropy for the CNNs (§4.2.1)."""
    if isinstance(model, CapsuleSegNet):
        return margin_loss(scores, target, ignore_index=IGNORE_INDEX)
    return pixel_cross_entropy(scores, target, ignore_index=IGNORE_INDEX)


def loss_fn(model: nn.Module, batch: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    """The engine's ``loss_fn(model, batch) -> (loss, logs)`` for ``(x, y)`` batches."""
    x, y = batch
    return model_loss(getattr(model, "module", model), model(x), y), {}


def predict(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Labels ``[B, H, W]``: the longest class capsule (Eq. 3.7) or the largest logit."""
    return model(x).argmax(1)


@torch.no_grad()
def evaluate(model: nn.Module, dataset: Dataset, batch_size: int = 8, device: str = "cpu") -> dict[str, Any]:
    """Dataset-level IoU per class and mIoU (Eq. 3.36, streamed) and the mean test loss.

    Returns:
        ``{"miou": float, "iou": [K] list (NaN for a class absent from prediction and
        ground truth), "pixel_accuracy": float, "loss": float}``.
    """
    was_training = model.training
    model.eval()
    confusion, loss_sum, pixels = StreamingConfusion(NUM_CLASSES, IGNORE_INDEX), 0.0, 0
    try:
        for x, y in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            x, y = x.to(device), y.to(device)
            scores = model(x)
            valid = int((y != IGNORE_INDEX).sum())
            loss_sum += float(model_loss(model, scores, y)) * valid
            pixels += valid
            confusion.update(scores.argmax(1), y)
    finally:
        model.train(was_training)
    return {"miou": confusion.mean_iou(), "iou": confusion.iou_per_class().tolist(),
            "pixel_accuracy": confusion.pixel_accuracy(), "loss": loss_sum / max(pixels, 1)}


def train(name: str, train_set: Dataset, test_set: Dataset | None = None, config: TrainConfig = TrainConfig(),
          initial_state: dict | None = None, **model_kwargs) -> tuple[nn.Module, list[dict[str, Any]]]:
    """Build ``models.create(name, **model_kwargs)`` and train it with the engine.

    ``initial_state`` (a ``state_dict``) starts from trained weights: fine-tuning.

    With a ``test_set``, the history records ``eval_loss`` and ``eval_miou`` every
    ``config.eval_every`` steps (the test-loss curves of Fig. 4.4). Weights are
    initialised from ``config.seed``, so one seed fixes weights, data order and augmentation.

    Returns:
        ``(model, history)``.
    """
    utils.seed_everything(config.seed)
    model = models.create(name, **model_kwargs)
    if initial_state is not None:
        model.load_state_dict(initial_state, strict=True)

    def eval_fn(m: nn.Module) -> dict[str, float]:
        result = evaluate(m, test_set, device=config.device)
        return {"loss": result["loss"], "miou": result["miou"]}

    trainer = Trainer(model, config, train_set, loss_fn, eval_fn if test_set is not None else None,
                      model_name=name, model_config=models.config_dict(model))
    return model, trainer.fit()


@dataclass(frozen=True)
class SegmentationStudy(study.Budget):
    """Chapter 1's study: every model × size × seed trained with one budget (Tables 4.2,
    4.3, 5.11).

    The thesis: 1,200 frames split 3 : 1, 128 × 128, Adadelta lr 1, batch 1, 30,000
    iterations (§3.1.1, Table 4.1). The defaults are a CPU-sized version of that: 96 / 32
    whole frames at 64 × 64 and 128 × 128, 450 steps of batch 1 with Adam at 1e-2, a
    linear warm-up over 5 % of the steps, then a cosine decay to 5 % (in a few hundred
    steps Adadelta at lr 1 leaves every model far from converged; the command's ``train``
    keeps the thesis' Adadelta for full runs). Whole frames, not crops: the capsule networks
    add each pixel's image coordinates to their pose votes, and a crop would move them.

    Attributes:
        models, seeds, sizes: the runs (square sides in pixels).
        train_frames, test_frames, data_seed, augment: the SynthRoad splits
            (``data.segmentation.synthroad_segmentation_splits``).
        model_kwargs: per model name, config overrides for ``models.create``.
        threads: torch's CPU threads (float sums are split by thread, so a run repeats bit
            for bit only at the same count); ``None``: ``utils.default_threads()``, recorded
            as the resolved count.
    """

    steps: int = 450
    batch_size: int = 1
    optimizer: str = "adam"
    lr: float = 1e-2
    betas: tuple[float, float] = (0.9, 0.999)
    lr_schedule: str = "cosine"
    warmup_fraction: float = 0.05
    final_lr_ratio: float = 0.05
    models: tuple[str, ...] = MODELS
    seeds: tuple[int, ...] = (0, 1, 2)
    sizes: tuple[int, ...] = (64, 128)
    train_frames: int = 96
    test_frames: int = 32
    augment: bool = True
    data_seed: int = 0
    model_kwargs: dict = field(default_factory=dict)
    threads: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("models", "seeds", "sizes"):  # yaml and JSON give lists
            object.__setattr__(self, name, tuple(getattr(self, name)))
        known = models.available(task="segmentation")
        unknown = [m for m in self.models if m not in known]
        if unknown:
            raise ValueError(f"models {unknown} are not chapter 1 segmentation models; choose from {', '.join(known)}")
        stray = [m for m in self.model_kwargs if m not in self.models]
        if stray:
            raise ValueError(f"model_kwargs names {stray}, which are not among models {list(self.models)}")
        if self.threads is None:
            object.__setattr__(self, "threads", utils.default_threads())
        if self.threads < 1:
            raise ValueError(f"threads={self.threads}: at least one thread")


def run_study(cfg: SegmentationStudy = SegmentationStudy(), out: str | Path | None = None,
              progress: bool = False) -> dict[str, Any]:
    """Train and evaluate every model × size × seed of ``cfg`` through ``study.Report``.

    Each run records per-class IoU and mIoU (Eq. 3.36) on the held-out frames, the test
    loss, the parameter count, the training time and the last training loss; the file is
    rewritten after every run, and started again with the same config the study skips the
    runs already in it. ``cfg.threads`` sets torch's thread count for the study (the
    caller's count is restored after it).

    Returns:
        The report (``study.Report.as_dict``); the file at ``out`` if given.
    """
    threads = torch.get_num_threads()  # restored after: a notebook's later cells keep their own count
    utils.set_deterministic(True, threads=cfg.threads)
    try:
        return _run_study(cfg, study.Report(STUDY, cfg, out, key=("model", "size", "seed")), progress)
    finally:
        torch.set_num_threads(threads)


def _run_study(cfg: SegmentationStudy, report: study.Report, progress: bool) -> dict[str, Any]:
    report.set_common(classes=list(SEMANTIC_CLASSES))
    for size in cfg.sizes:
        todo = [(name, seed) for name in cfg.models for seed in cfg.seeds
                if not report.done(model=name, size=size, seed=seed)]
        if not todo:  # a resumed study renders no frames for a finished size
            continue
        train_set, test_set = synthroad_segmentation_splits(size, cfg.train_frames, cfg.test_frames,
                                                            seed=cfg.data_seed, augment=cfg.augment)
        for name, seed in todo:
            start = time.perf_counter()
            model, history = train(name, train_set, None, cfg.train_config(seed, log_every=10, progress=progress),
                                   **cfg.model_kwargs.get(name, {}))
            seconds = time.perf_counter() - start
            scores = evaluate(model, test_set)
            report.add({"model": name, "size": size, "seed": seed, "miou": scores["miou"], "iou": scores["iou"],
                        "test_loss": scores["loss"], "parameters": utils.count_parameters(model),
                        "train_seconds": round(seconds, 1), "final_train_loss": history[-1]["loss"]})
    return report.as_dict()


def summarize(report: dict[str, Any]) -> dict[tuple[str, int], dict[str, study.Spread]]:
    """Per (model, size) of a study report: ``study.Spread`` (mean, sample std with ddof=1,
    seed count) of ``"miou"`` and of each class IoU, keyed by the class name
    (:data:`SEMANTIC_CLASSES`); a class absent from a run's predictions and labels (NaN,
    null in the file) is left out of that class's spread."""
    runs = [{**run, **dict(zip(SEMANTIC_CLASSES, run["iou"]))} for run in report["runs"]]
    return study.summarize(runs, by=("model", "size"), metrics=("miou",) + tuple(SEMANTIC_CLASSES))
