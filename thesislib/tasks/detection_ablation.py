"""The Table 4.7 analogue: every YOLOv5 variant of the thesis, several seeds, one equal budget.

``python -m thesislib detect ablation --out results/detection_ablation.json`` trains each
variant on the same SynthRoad frames (exported as KITTI and read back) for the same number
of steps per seed, evaluates mAP@0.5 and mAP@0.5:0.95 on held-out frames, measures FPS
(fused model, batch 1) and writes one JSON file with the exact command, config, seeds,
versions and machine. The thesis' own numbers (3,000 Auckland frames, 150 epochs, a K80 GPU)
sit beside ours in the notebook; ours are a CPU-sized budget and say so.
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from thesislib import utils
from thesislib.data.detection import DetectionDataset
from thesislib.data.synthetic import SynthRoad
from thesislib.metrics.detection import images_per_second
from thesislib.tasks.ablation_report import AblationReport, TrainingBudget
from thesislib.tasks.detection import evaluate_detector, train_detector

__all__ = ["AblationConfig", "THESIS_TABLE_4_7", "VARIANTS", "run_ablation", "summary_rows"]

#: Table 4.7 (batch 16): method -> (mAP@0.5 %, mAP@0.5:0.95 %, FPS).
THESIS_TABLE_4_7 = {
    "SSD": (98.10, 85.60, 39), "YOLOv4": (97.60, 77.90, 35), "YOLOv5": (98.40, 87.30, 37),
    "YOLOv5-CA": (97.80, 82.10, 36), "YOLOv5-CA-Transformer": (97.80, 82.30, 35),
    "YOLOv5-SE": (95.90, 72.20, 37), "YOLOv5-SE-Transformer": (96.50, 77.80, 37),
    "YOLOv5-CBAM": (98.90, 88.10, 36), "YOLOv5-CBAM-Transformer": (99.50, 88.70, 37),
}
#: Our registry suffix for each thesis row (SSD and YOLOv4 are not re-implemented).
VARIANTS = {"": "YOLOv5", "-ca": "YOLOv5-CA", "-ca-tr": "YOLOv5-CA-Transformer", "-se": "YOLOv5-SE",
            "-se-tr": "YOLOv5-SE-Transformer", "-cbam": "YOLOv5-CBAM", "-cbam-tr": "YOLOv5-CBAM-Transformer",
            "-se-c3": "YOLOv5-SE (in every backbone C3)"}


@dataclass(frozen=True)
class AblationConfig(TrainingBudget):
    """One equal budget for all variants (the training fields: :class:`TrainingBudget`).

    Attributes:
        size_letter: the YOLOv5 size every variant is built at (``n`` fits a CPU).
        width: overrides the size's width multiple (0.125 = half of yolov5n; ``None``: keep it).
        variants: registry suffixes (keys of :data:`VARIANTS`).
        seeds: one run per seed and variant (weights, data order and flips follow it).
        image_size: ``(H, W)`` of the SynthRoad frames.
        train_frames, val_frames: SynthRoad frames (held-out ones come from other seeds' scenes).
    """

    size_letter: str = "n"
    width: float | None = 0.125
    variants: tuple[str, ...] = tuple(VARIANTS)
    seeds: tuple[int, ...] = (0, 1)
    image_size: tuple[int, int] = (128, 416)
    train_frames: int = 256
    val_frames: int = 64
    fps_iterations: int = 10


def _datasets(cfg: AblationConfig, folder: Path) -> tuple[DetectionDataset, DetectionDataset]:
    synth = SynthRoad(seed=0, size=cfg.image_size)
    synth.export_kitti(folder / "train", cfg.train_frames)
    synth.export_kitti(folder / "val", cfg.val_frames, start=10**6)  # scenes never trained on
    # KITTI's "moderate" difficulty, as in the notebook: >= 6.7 % of the image height tall,
    # at most partly occluded, at most 30 % truncated.
    moderate = dict(min_height=0.067 * cfg.image_size[0], max_occlusion=1, max_truncation=0.3)
    return (DetectionDataset(folder / "train", cfg.image_size, flip=True, **moderate),
            DetectionDataset(folder / "val", cfg.image_size, **moderate))


def run_ablation(cfg: AblationConfig = AblationConfig(), out: str | Path | None = None,
                 progress: bool = False, command: str | None = None) -> dict:
    """Train and evaluate every variant for every seed; write the report to ``out`` (JSON).

    Resumable: the report is an :class:`~thesislib.tasks.ablation_report.AblationReport`.

    Returns:
        ``{"command", "config", "environment", "runs": [{variant, name, seed, map50,
        map50_95, precision, recall, fps, params, gflops_640, train_seconds}, ...]}``.
    """
    report = AblationReport(cfg, out, command or f"run_ablation({cfg!r})", key=("variant", "seed"))
    with tempfile.TemporaryDirectory() as tmp:
        train_set, val_set = _datasets(cfg, Path(tmp))
        for suffix in cfg.variants:
            name = f"yolov5{cfg.size_letter}{suffix}"
            for seed in cfg.seeds:
                if report.done(variant=suffix, seed=seed):
                    continue
                start = time.perf_counter()
                run = train_detector(name, train_set, cfg.train_config(seed, progress),
                                     **({} if cfg.width is None else {"width": cfg.width}))
                seconds = time.perf_counter() - start
                metrics = evaluate_detector(run.model, val_set)
                torch.manual_seed(seed)
                report.add(dict(
                    variant=suffix, name=name, seed=seed,
                    **{k: metrics[k] for k in ("map50", "map50_95", "precision", "recall")},
                    fps=images_per_second(run.model, cfg.image_size, 1, cfg.fps_iterations),
                    params=utils.count_parameters(run.model),
                    gflops_640=utils.count_flops(run.model, torch.zeros(1, 3, 640, 640)) / 1e9,
                    train_seconds=seconds, history=run.history))
                if progress:
                    print(f"{name} seed {seed}: mAP@0.5 {metrics['map50']:.3f}, "
                          f"mAP@0.5:0.95 {metrics['map50_95']:.3f}", flush=True)
    return report.write()


def _nan(value) -> float:
    return math.nan if value is None else value  # the report stores NaN as null


def summary_rows(report: dict) -> list[dict]:
    """Per variant: mean and spread (sample std over seeds) of mAP@0.5, mAP@0.5:0.95 and FPS,
    and the paired difference to the plain YOLOv5 of the same seed (the ablation delta)."""
    runs = report["runs"]
    baseline = {r["seed"]: r for r in runs if r["variant"] == ""}
    rows = []
    for suffix in dict.fromkeys(r["variant"] for r in runs):
        mine = [r for r in runs if r["variant"] == suffix]
        row = dict(variant=suffix, name=mine[0]["name"], thesis_name=VARIANTS.get(suffix, suffix),
                   seeds=len(mine), params=mine[0]["params"], gflops_640=mine[0]["gflops_640"])
        for key in ("map50", "map50_95", "fps"):
            values = np.array([_nan(r[key]) for r in mine], dtype=np.float64)
            row[key] = float(values.mean())
            row[f"{key}_std"] = float(values.std(ddof=1)) if len(values) > 1 else float("nan")
        for key in ("map50", "map50_95"):
            deltas = np.array([_nan(r[key]) - _nan(baseline[r["seed"]][key]) for r in mine if r["seed"] in baseline])
            row[f"delta_{key}"] = float(deltas.mean()) if len(deltas) else float("nan")
            row[f"delta_{key}_std"] = float(deltas.std(ddof=1)) if len(deltas) > 1 else float("nan")
        rows.append(row)
    return rows

