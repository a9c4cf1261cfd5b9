"""Chapter 1's study: every model × size × seed trained with one budget, the runs behind
Tables 4.2, 4.3 and 5.11 (thesis §4.2.1, §5.4).

``python -m thesislib segment study --out results/segmentation_ablation.json`` runs it. The
results file is a ``thesislib.study`` report (study :data:`STUDY`), read back with
``study.load(path, study=STUDY)`` and summarised by :func:`summarize`; the training and the
evaluation of each run are ``tasks.segmentation``'s.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


from thesislib import models, study, utils
from thesislib.data.frame import SEMANTIC_CLASSES
from thesislib.data.segmentation import synthroad_segmentation_splits
from thesislib.tasks import segmentation as task

__all__ = ["STUDY", "SegmentationStudy", "run_study", "summarize"]

#: The study's name in its results file (``study.load(path, study=STUDY)``).
STUDY = "segmentation"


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
    """

    # Every budget field is set here, also where it equals study.Budget's default: the
    # recorded results file holds these values, and they must not move with the base class.
    steps: int = 450
    batch_size: int = 1
    optimizer: str = "adam"
    lr: float = 1e-2
    betas: tuple[float, float] = (0.9, 0.999)
    lr_schedule: str = "cosine"
    warmup_fraction: float = 0.05
    final_lr_ratio: float = 0.05
    models: tuple[str, ...] = task.MODELS
    seeds: tuple[int, ...] = (0, 1, 2)
    sizes: tuple[int, ...] = (64, 128)
    train_frames: int = 96
    test_frames: int = 32
    augment: bool = True
    data_seed: int = 0
    model_kwargs: dict = field(default_factory=dict)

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


@study.deterministic
def run_study(cfg: SegmentationStudy = SegmentationStudy(), out: str | Path | None = None,
              progress: bool = False) -> dict[str, Any]:
    """Train and evaluate every model × size × seed of ``cfg`` through ``study.Report``.

    Each run records per-class IoU and mIoU (Eq. 3.36) on the held-out frames, the test
    loss, the parameter count, the training time and the last training loss; the file is
    rewritten after every run, and started again with the same config the study skips the
    runs already in it; it runs at ``cfg.threads`` threads (``study.deterministic``).

    Returns:
        The report (``study.Report.as_dict``); the file at ``out`` if given.
    """
    report = study.Report(STUDY, cfg, out, key=("model", "size", "seed"))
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
            model, history = task.train(name, train_set, None,
                                        cfg.train_config(seed, log_every=10, progress=progress),
                                        **cfg.model_kwargs.get(name, {}))
            seconds = time.perf_counter() - start
            scores = task.evaluate(model, test_set)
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
