"""The Table 4.7 analogue: every YOLOv5 variant of the thesis, several seeds, one equal budget.

``python -m thesislib detect study --out results/detection_ablation.json`` trains each
variant on the same SynthRoad frames (``data.detection.synthroad_detection``: exported as
KITTI, read back with the "moderate" filter) for the same number of steps per seed,
evaluates mAP@0.5 and mAP@0.5:0.95 on held-out frames, measures FPS (fused model, batch 1)
and writes one results file through ``thesislib.study`` (the command, config, provenance
and every run, rewritten after each run, resumable). The thesis' own numbers (its Auckland frames, 150 epochs, Colab's K80 GPU, §4.1.3,
§4.2.3) sit beside ours in the notebook; ours are a CPU-sized budget and say so.

The thesis' tables of the detection chapter live here, typed once, and the notebook prints
them from here: Table 4.7 (the variants), Table 5.1 (light models), Tables 5.2 and 5.3
(mAP@0.5 of YOLOv5-CBAM-Transformer and YOLOv5-CBAM over batch size and epochs).
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from thesislib import study, utils
from thesislib.data.detection import synthroad_detection
from thesislib.metrics.detection import images_per_second
from thesislib.models.yolov5 import SIZES
from thesislib.tasks.detection import evaluate_detector, train_detector

__all__ = ["DetectionStudy", "STUDY", "TABLE_5_2_EPOCHS", "THESIS_TABLE_4_7", "THESIS_TABLE_5_1", "THESIS_TABLE_5_2",
           "THESIS_TABLE_5_3", "VARIANTS", "paired_verdict", "run_study", "summary_rows", "table_4_7_vs_5_3",
           "thesis_gaps"]

#: Table 4.7 (batch 16): method -> (mAP@0.5 %, mAP@0.5:0.95 %, FPS).
THESIS_TABLE_4_7 = {
    "SSD": (98.10, 85.60, 39), "YOLOv4": (97.60, 77.90, 35), "YOLOv5": (98.40, 87.30, 37),
    "YOLOv5-CA": (97.80, 82.10, 36), "YOLOv5-CA-Transformer": (97.80, 82.30, 35),
    "YOLOv5-SE": (95.90, 72.20, 37), "YOLOv5-SE-Transformer": (96.50, 77.80, 37),
    "YOLOv5-CBAM": (98.90, 88.10, 36), "YOLOv5-CBAM-Transformer": (99.50, 88.70, 37),
}
#: Table 5.1: (network, input side in pixels, GFLOPs, parameters in millions), the thesis' rows
#: in its order (Shufflev2-YOLOv5 twice, at two input sizes).
THESIS_TABLE_5_1 = (
    ("YOLO-fastest", 320, 0.25, 0.35), ("Shufflev2-YOLOv5", 320, 1.43, 1.62), ("Shufflev2-YOLOv5", 416, 2.42, 1.62),
    ("YOLOv4-tiny", 416, 5.62, 8.86), ("YOLOv3-tiny", 416, 6.96, 6.06), ("YOLOv5", 640, 17.0, 7.30),
)
#: The epoch columns of Tables 5.2 and 5.3.
TABLE_5_2_EPOCHS = (100, 110, 120, 130, 140, 150, 160, 170, 180)
#: Table 5.2, YOLOv5-CBAM-Transformer: batch size -> mAP@0.5 (%) at each of TABLE_5_2_EPOCHS.
THESIS_TABLE_5_2 = {
    32: (62.0, 62.9, 65.1, 70.1, 69.8, 73.1, 69.7, 68.8, 66.5),
    16: (90.7, 92.0, 96.3, 97.9, 99.1, 99.5, 98.3, 97.6, 95.9),
    8: (93.4, 93.2, 93.5, 92.2, 94.0, 94.3, 95.9, 98.4, 96.2),
    4: (70.9, 77.7, 76.9, 77.2, 80.8, 82.2, 83.7, 88.6, 85.4),
}
#: Table 5.3, YOLOv5-CBAM: batch size -> mAP@0.5 (%) at each of TABLE_5_2_EPOCHS.
THESIS_TABLE_5_3 = {
    32: (65.4, 69.9, 67.4, 64.7, 66.9, 65.8, 64.2, 60.5, 57.3),
    16: (63.6, 66.6, 67.3, 69.0, 69.8, 67.4, 67.9, 66.3, 63.2),
    8: (85.5, 87.9, 88.7, 88.3, 86.9, 83.1, 81.0, 77.4, 80.6),
    4: (90.9, 92.6, 95.3, 98.9, 96.5, 95.9, 96.8, 96.0, 95.1),
}
#: Our registry suffix for each thesis row (SSD and YOLOv4 are not re-implemented).
VARIANTS = {"": "YOLOv5", "-ca": "YOLOv5-CA", "-ca-tr": "YOLOv5-CA-Transformer", "-se": "YOLOv5-SE",
            "-se-tr": "YOLOv5-SE-Transformer", "-cbam": "YOLOv5-CBAM", "-cbam-tr": "YOLOv5-CBAM-Transformer",
            "-se-c3": "YOLOv5-SE (in every backbone C3)"}
#: The study name its results file records (``study.load(path, study=STUDY)``).
STUDY = "detection"


@dataclass(frozen=True)
class DetectionStudy(study.Budget):
    """One equal budget for all variants (the training fields: :class:`thesislib.study.Budget`;
    Adam's beta1 is YOLO's momentum 0.937, as in the thesis' settings ``detection.THESIS_TRAIN``).

    Attributes:
        size_letter: the YOLOv5 size every variant is built at (``n`` fits a CPU).
        width: overrides the size's width multiple (0.125 = half of yolov5n; ``None``: keep it).
        variants: registry suffixes (keys of :data:`VARIANTS`).
        seeds: one run per seed and variant (weights, data order and flips follow it).
        image_size: ``(H, W)`` of the SynthRoad frames.
        train_frames, val_frames: SynthRoad frames (``synthroad_detection``: the held-out ones
            are scenes no training frame reaches).
        fps_iterations: timed forward passes of the FPS column.
    """

    betas: tuple[float, float] = (0.937, 0.999)
    size_letter: str = "n"
    width: float | None = 0.125
    variants: tuple[str, ...] = tuple(VARIANTS)
    seeds: tuple[int, ...] = (0, 1)
    image_size: tuple[int, int] = (128, 416)
    train_frames: int = 256
    val_frames: int = 64
    fps_iterations: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown:
            raise ValueError(f"variants {unknown} unknown; choose from {list(VARIANTS)} ('' is plain YOLOv5)")
        if self.size_letter not in SIZES:
            raise ValueError(f"size_letter {self.size_letter!r} unknown; choose from {', '.join(SIZES)}")


def thesis_gaps() -> dict[str, float]:
    """Table 4.7, column mAP@0.5: each variant's difference to the plain YOLOv5 row, in points."""
    base = THESIS_TABLE_4_7["YOLOv5"][0]
    return {name: row[0] - base for name, row in THESIS_TABLE_4_7.items() if name.startswith("YOLOv5-")}


def table_4_7_vs_5_3() -> dict:
    """Where the thesis disagrees with itself about YOLOv5-CBAM: Table 4.7 lists it at batch
    size 16 (its "Batch sizes" column) with its mAP@0.5, while Table 5.3's batch-16 row, over
    every epoch count, never comes near; Table 5.3's best cell has that mAP at batch size 4."""
    best_batch, best = max(((b, max(row)) for b, row in THESIS_TABLE_5_3.items()), key=lambda t: t[1])
    row = THESIS_TABLE_5_3[best_batch]
    return dict(table_4_7=THESIS_TABLE_4_7["YOLOv5-CBAM"][0], table_5_3_batch16_best=max(THESIS_TABLE_5_3[16]),
                table_5_3_best=best, table_5_3_best_batch=best_batch,
                table_5_3_best_epochs=TABLE_5_2_EPOCHS[row.index(best)])


def paired_verdict(delta: float, spread: float) -> str:
    """The book's one rule (:func:`thesislib.study.beyond_spread`) as the detection chapter
    words it, for two detectors trained with the same seeds."""
    beyond = study.beyond_spread(delta, spread)
    if beyond is None:
        return "one seed: no spread to compare with"
    return "larger than twice its spread over seeds" if beyond else "not larger than twice its spread over seeds"


def run_study(cfg: DetectionStudy = DetectionStudy(), out: str | Path | None = None,
              progress: bool = False, command: str | None = None) -> dict:
    """Train and evaluate every variant for every seed; the results file is ``out``.

    Resumable: a :class:`thesislib.study.Report` keyed by ``(variant, seed)``, rewritten after
    every run; started again with the same config it skips the finished runs.

    Returns:
        The report (``study.load``'s shape); each run ``{variant, name, seed, map50, map50_95,
        precision, recall, fps, params, gflops_640, train_seconds, history, code}``.
    """
    report = study.Report(STUDY, cfg, out, key=("variant", "seed"), command=command)
    with tempfile.TemporaryDirectory() as tmp:
        train_set, val_set = synthroad_detection(tmp, cfg.image_size, cfg.train_frames, cfg.val_frames)
        for suffix in cfg.variants:
            name = f"yolov5{cfg.size_letter}{suffix}"
            for seed in cfg.seeds:
                if report.done(variant=suffix, seed=seed):
                    continue
                start = time.perf_counter()
                run = train_detector(name, train_set, cfg.train_config(seed, progress=progress),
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


def summary_rows(report: dict) -> list[dict]:
    """Per variant: mean and sample std over seeds (``study.summarize``) of mAP@0.5,
    mAP@0.5:0.95 and FPS, and the seed-paired gap to the plain YOLOv5 (``study.compare``,
    the ablation delta; NaN without a plain YOLOv5 run)."""
    runs = report["runs"]
    spreads = study.summarize(runs, by=("variant",), metrics=("map50", "map50_95", "fps"))
    has_baseline = any(r["variant"] == "" for r in runs)
    rows = []
    for (suffix,), spread in spreads.items():
        first = next(r for r in runs if r["variant"] == suffix)
        row = dict(variant=suffix, name=first["name"], thesis_name=VARIANTS.get(suffix, suffix),
                   seeds=sum(r["variant"] == suffix for r in runs), params=first["params"],
                   gflops_640=first["gflops_640"])
        for key, value in spread.items():
            row[key], row[f"{key}_std"] = value.mean, value.std
        for key in ("map50", "map50_95"):
            gap = study.compare(runs, key, a={"variant": suffix}, b={"variant": ""}) if has_baseline \
                else study.Gap(math.nan, math.nan, 0)
            row[f"delta_{key}"], row[f"delta_{key}_std"] = gap.delta, gap.std
        rows.append(row)
    return rows
