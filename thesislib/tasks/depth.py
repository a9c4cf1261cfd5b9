"""Chapter 3's task glue: loss, training through the engine, KITTI-protocol evaluation and the
thesis' tables (§4.2.2); the seeds × models × budgets sweep behind the chapter's Table 4.5/4.6
analogues is ``tasks.depth_study``.

The networks predict at half resolution; the loss and the metrics compare at the ground
truth's resolution after bilinear up-sampling (KITTI's protocol up-samples predictions,
never the ground truth). The thesis trains with Adam, lr 1e-4, batch 1, 30 epochs (§4.1.2)
on 3,500 KITTI frames at 320×1024 (§4.2.2); it does not name its loss, so :func:`loss_fn`
offers DenseDepth's (λ 0.1 on L1 + gradient + SSIM) and an L1 on log depth (the chapter's).

The thesis' depth tables are typed here once (:data:`THESIS_TABLE_4_5`,
:data:`THESIS_TABLE_4_6`), beside the published KITTI rows the chapter quotes
(:data:`PUBLISHED_KITTI`); the notebook prints them from here.
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.data import DataLoader, Dataset

from thesislib import models, utils
from thesislib.config import ConfigError, check_choice
from thesislib.data.depth import KittiLidarDepth, synthroad_depth
from thesislib.data.frame import SEMANTIC_CLASSES
from thesislib.engine import TrainConfig, Trainer
from thesislib.losses.depth import densedepth_loss, log_l1_loss
from thesislib.metrics.depth import DepthErrorAccumulator

__all__ = ["LOSSES", "PUBLISHED_KITTI", "THESIS_TABLE_4_5", "THESIS_TABLE_4_6", "DepthData", "DepthTrainConfig",
           "ThesisTrainConfig", "errors_by_class", "evaluate", "loss_fn", "predict", "synthroad_splits", "train"]

#: Table 4.5 ("validation results in different settings of epoch"), the thesis' Swin model:
#: epochs -> its row (training loss and the KITTI metrics, as the table prints them).
THESIS_TABLE_4_5 = {
    20: dict(loss=0.689, a1=0.8748, a2=0.9642, a3=0.986, abs_rel=0.114, rmse=4.291, rmse_log=0.1792, sq_rel=0.7615),
    25: dict(loss=0.6882, a1=0.873, a2=0.9639, a3=0.9863, abs_rel=0.1155, rmse=4.231, rmse_log=0.1794, sq_rel=0.7443),
    30: dict(loss=0.668, a1=0.869, a2=0.9627, a3=0.9857, abs_rel=0.1167, rmse=4.083, rmse_log=0.1824, sq_rel=0.7397),
    35: dict(loss=0.671, a1=0.862, a2=0.9615, a3=0.9854, abs_rel=0.1173, rmse=4.211, rmse_log=0.1931, sq_rel=0.7429),
}
#: Table 4.6, its two columns: "DensDepth" (the thesis' spelling) and "Ours" (the Swin model).
THESIS_TABLE_4_6 = {
    "DensDepth": dict(loss=0.704, a1=0.853, a2=0.959, a3=0.9849, abs_rel=0.125, rmse=4.548, rmse_log=0.188, sq_rel=0.874),
    "Ours": dict(loss=0.688, a1=0.869, a2=0.962, a3=0.985, abs_rel=0.117, rmse=4.228, rmse_log=0.182, sq_rel=0.745),
}
#: Published KITTI Eigen-split rows (0-80 m), quoted for scale, not reproduced: each names its
#: source table and row; the metrics are the columns of that table under our names.
PUBLISHED_KITTI = {
    "DenseDepth": dict(
        source="Alhashim & Wonka 2018 (arXiv:1812.11941), the paper's KITTI comparison table, row 'Ours' "
               "(columns delta_1-3, rel, sq. rel, rms and the RMSE-log column)",
        a1=0.886, a2=0.965, a3=0.986, abs_rel=0.093, sq_rel=0.589, rmse=4.170, rmse_log=0.171),
    "NeWCRFs Swin-L": dict(
        source="Yuan et al. 2022, the README of aliyun/NeWCRFs, table 'Models', row KITTI_Eigen "
               "(columns Abs.Rel., Sqr.Rel, RMSE, RMSElog, a1-a3)",
        a1=0.975, a2=0.997, a3=0.999, abs_rel=0.0520, sq_rel=0.1482, rmse=2.0716, rmse_log=0.0780),
}


def predict(model: nn.Module, image: torch.Tensor, size: tuple[int, int] | None = None) -> torch.Tensor:
    """Depth ``[B, 1, h, w]`` metres, bilinearly up-sampled to ``size`` (default: the input's)."""
    depth = model(image)  # B, 1, H/2, W/2
    size = size or tuple(image.shape[-2:])
    return F.interpolate(depth, size=size, mode="bilinear", align_corners=False)


def loss_fn(model: nn.Module, batch: dict[str, torch.Tensor], loss: str = "densedepth"
            ) -> tuple[torch.Tensor, dict[str, float]]:
    """The engine's ``loss_fn`` at the ground truth's resolution: ``"densedepth"``
    (λ 0.1 L1 + gradient + SSIM) or ``"log_l1"`` (L1 on log depth)."""
    pred = predict(model, batch["image"], tuple(batch["depth"].shape[-2:]))
    if loss == "log_l1":
        value = log_l1_loss(pred, batch["depth"], batch["mask"])
        return value, {}
    net = getattr(model, "module", model)
    return densedepth_loss(pred, batch["depth"], batch["mask"], max_depth=net.config.max_depth)


@torch.no_grad()
def evaluate(model: nn.Module, dataset: Dataset, crop: str | None = None, max_depth: float = 80.0,
             min_depth: float = 1e-3, median_scaling: bool = False, batch_size: int = 1
             ) -> tuple[dict[str, float], DepthErrorAccumulator]:
    """The KITTI metrics averaged per image (monodepth2's protocol) over ``dataset``.

    Returns:
        ``(means, accumulator)``; the accumulator keeps the per-image values.
    """
    was_training = model.training
    model.eval()
    acc = DepthErrorAccumulator(min_depth=min_depth, max_depth=max_depth, crop=crop,
                                median_scaling=median_scaling)
    try:
        for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            pred = predict(model, batch["image"], tuple(batch["depth"].shape[-2:]))
            acc.update(batch["depth"], pred, batch["mask"])
    finally:
        model.train(was_training)
    return acc.compute(), acc


@torch.no_grad()
def errors_by_class(model: nn.Module, dataset: KittiLidarDepth, max_depth: float = 80.0
                    ) -> dict[str, dict[str, float]]:
    """abs_rel and a1 pooled over the pixels of each semantic class of SynthRoad's ground
    truth (sky excluded: beyond the cap): where the thin objects of Figs. 5.10–5.12 (trees,
    signs) stand against road and buildings. Classes with no scored pixel are left out."""
    was_training = model.training
    model.eval()
    sums: dict[str, list[float]] = {}
    try:
        for i in range(len(dataset)):
            item, semantic = dataset[i], dataset.semantic(i)
            gt = item["depth"][0].numpy().astype(np.float64)
            pred = predict(model, item["image"][None], gt.shape)[0, 0].numpy().astype(np.float64)
            pred = np.clip(pred, 1e-3, max_depth)
            for index, name in enumerate(SEMANTIC_CLASSES):
                scored = (semantic == index) & item["mask"][0].numpy() & (gt > 1e-3) & (gt < max_depth)
                if scored.any():
                    ratio = np.maximum(gt[scored] / pred[scored], pred[scored] / gt[scored])
                    total = sums.setdefault(name, [0.0, 0.0, 0.0])
                    total[0] += float(np.sum(np.abs(gt[scored] - pred[scored]) / gt[scored]))
                    total[1] += float(np.sum(ratio < 1.25))
                    total[2] += float(scored.sum())
    finally:
        model.train(was_training)
    return {name: {"abs_rel": t[0] / t[2], "a1": t[1] / t[2], "pixels": t[2]} for name, t in sums.items()}


def synthroad_splits(size: tuple[int, int], n_train: int, n_test: int, seed: int = 0
                     ) -> tuple[KittiLidarDepth, KittiLidarDepth]:
    """Train and held-out SynthRoad frames (disjoint frame indices of one generator), each
    written in the KITTI layout and read back through the KITTI reader."""
    return synthroad_depth(size, n_train, seed=seed), synthroad_depth(size, n_test, start=n_train, seed=seed)


#: The losses :func:`loss_fn` offers.
LOSSES = ("log_l1", "densedepth")


@dataclass(frozen=True)
class DepthData:
    """Where a run's frames come from. Without a KITTI folder: SynthRoad frames ``0 ..
    n_train - 1`` to train on and the next ``n_test`` held out (:func:`synthroad_splits`);
    the defaults are the thesis' 3,500 training frames and its 7:3 split (§4.2.2). With a
    KITTI folder in the Eigen-split layout, ``split_file`` is the BTS-style list and
    ``depth_root`` the folder its depth paths are relative to."""

    n_train: int = 3500
    n_test: int = 1500
    split_file: str | None = None
    depth_root: str | None = None


@dataclass(frozen=True)
class ThesisTrainConfig(TrainConfig):
    """The engine's settings with the thesis' as defaults (§4.1.2): Adam, lr 1e-4, batch 1,
    30 epochs of its 3,500 KITTI frames (§4.2.2); a checkpoint per epoch. A class rather than
    an instance, so that ``train.lr=...`` keeps the other thesis defaults and ``--help`` lists them."""

    max_steps: int = 30 * 3500
    batch_size: int = 1
    lr: float = 1e-4
    optimizer: str = "adam"
    checkpoint_every: int = 3500
    log_every: int = 100


@dataclass(frozen=True)
class DepthTrainConfig:
    """One training run of chapter 3; the defaults are the thesis' full settings (§4.1.2,
    §4.2.2; Swin-T is our choice of size, §3.1.2 names none).

    Attributes:
        model: a registry name of a depth network (``models.available(task="depth")``); a
            Swin decoder variant is its own name (e.g. ``swin-depth-n-skips``).
        size: network input (H, W), multiples of 32.
        loss: ``"log_l1"`` (the chapter's) or ``"densedepth"`` (:func:`loss_fn`).
        data: the frames (:class:`DepthData`).
        train: the engine's settings; with ``eval_every`` and held-out frames, the history
            rows carry ``eval_abs_rel`` etc.
    """

    model: str = "swin-depth-t"
    size: tuple[int, int] = (320, 1024)
    loss: str = "log_l1"
    data: DepthData = DepthData()
    train: ThesisTrainConfig = ThesisTrainConfig()

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", tuple(self.size))
        check_choice("model", self.model, models.available(task="depth"), "a depth model")
        check_choice("loss", self.loss, LOSSES, "a depth loss")
        if len(self.size) != 2 or any(s <= 0 or s % 32 for s in self.size):
            raise ConfigError(f"size={list(self.size)}: expected (H, W), positive multiples of 32")


def train(config: DepthTrainConfig, train_set: Dataset, test_set: Dataset | None = None
          ) -> tuple[nn.Module, list[dict[str, Any]], float]:
    """Build ``config.model``, train it with the engine; returns ``(model, history, seconds)``.

    With ``test_set`` and ``config.train.eval_every``, the history rows carry ``eval_abs_rel`` etc.
    """
    utils.seed_everything(config.train.seed)
    model = models.create(config.model)

    def eval_fn(m):
        return evaluate(m, test_set)[0]

    trainer = Trainer(model, config.train, train_set, functools.partial(loss_fn, loss=config.loss),
                      eval_fn=eval_fn if (test_set is not None and config.train.eval_every) else None,
                      model_name=config.model, model_config=models.config_dict(model))
    start = time.perf_counter()
    history = trainer.fit()
    return model, history, time.perf_counter() - start
