"""``python -m thesislib detect train|eval|ablation``: the vehicle detector at full scale (§4.1.3, §4.2.3).

* ``train --data PATH --model yolov5s-cbam-tr --out runs/detect [--hyp thesis|v5] [--epochs 150]
  [--size 640 640] [--device cuda --amp --channels-last] [key=value ...]``: KITTI-object or
  YOLO-format folders (``data.detection.open_detection_folder``); the thesis' Adam, lr 1e-4,
  batch 16, 150 epochs are the defaults, ``--hyp v5`` selects YOLOv5 v5.0's SGD settings, and
  ``key=value`` overrides any ``TrainConfig`` field. ``--val-data`` adds mAP evaluations.
  Without ``--data`` it trains on SynthRoad frames.
* ``eval --checkpoint runs/detect/ckpt-*.pt --data PATH``: mAP@0.5, mAP@0.5:0.95, P, R, FPS.
* ``ablation --out results/detection_ablation.json``: the Table 4.7 detectors × seeds on
  SynthRoad at a CPU-sized budget (``thesislib.tasks.detection_ablation``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import torch
import yaml

from thesislib import models
from thesislib.checkpoint import load_checkpoint
from thesislib.cli import add_config_arguments, parse_overrides
from thesislib.data.detection import DetectionDataset
from thesislib.data.synthetic import SynthRoad
from thesislib.engine import TrainConfig
from thesislib.metrics.detection import images_per_second
from thesislib.tasks import detection as task
from thesislib.tasks import detection_ablation as ablation


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("action", choices=("train", "eval", "ablation"))
    parser.add_argument("--data", type=Path, default=None, help="KITTI-object or YOLO folder; none: SynthRoad")
    parser.add_argument("--val-data", type=Path, default=None, help="train: folder evaluated during training")
    parser.add_argument("--model", default="yolov5s-cbam-tr", metavar="NAME",
                        choices=[n for n in models.available() if n.startswith("yolov5")])
    parser.add_argument("--num-classes", type=int, default=1, help="1: every Car/Van/Truck is 'vehicle'")
    parser.add_argument("--size", type=int, nargs=2, default=[640, 640], metavar=("H", "W"))
    parser.add_argument("--hyp", choices=("thesis", "v5"), default="thesis")
    parser.add_argument("--epochs", type=int, default=150)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--amp", action="store_true", help="bfloat16 autocast (GPU)")
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument("--checkpoint", type=Path, default=None, help="eval: a ckpt-*.pt file")
    parser.add_argument("--out", type=Path, default=None, help="train: checkpoint folder; ablation: JSON file")
    parser.add_argument("--frames", type=int, default=2250, help="SynthRoad training frames (thesis: 3:1 of 3,000)")
    parser.add_argument("--variants", nargs="+", default=[v.lstrip("-") or "plain" for v in ablation.VARIANTS],
                        help="ablation: name suffixes (plain, ca, ca-tr, se, se-tr, cbam, cbam-tr, se-c3)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="ablation: seeds")
    parser.add_argument("--steps", type=int, default=ablation.AblationConfig.steps, help="ablation: steps per run")
    parser.add_argument("--width", type=float, default=ablation.AblationConfig.width,
                        help="ablation: width multiple of every variant")
    parser.add_argument("--batch-size", type=int, default=ablation.AblationConfig.batch_size, help="ablation")
    parser.add_argument("--size-letter", default=ablation.AblationConfig.size_letter, choices=("n", "s", "m"),
                        help="ablation: the YOLOv5 size of every variant")
    parser.add_argument("--train-frames", type=int, default=ablation.AblationConfig.train_frames)
    parser.add_argument("--val-frames", type=int, default=ablation.AblationConfig.val_frames)
    add_config_arguments(parser)


def _dataset(args: argparse.Namespace, root: Path | None, train: bool) -> DetectionDataset:
    if root is None:  # SynthRoad, rendered and exported once per folder
        root = Path("runs/synthroad_detect") / ("train" if train else "val")
        if not (root / "training").exists():
            n = args.frames if train else max(args.frames // 3, 1)
            SynthRoad(seed=0, size=tuple(args.size)).export_kitti(root, n, start=0 if train else 10**6)
    return DetectionDataset(root, tuple(args.size), flip=train)


def _train(args: argparse.Namespace) -> int:
    base = task.THESIS_TRAIN if args.hyp == "thesis" else task.V5_TRAIN
    train_set = _dataset(args, args.data, train=True)
    steps = args.epochs * max(len(train_set) // base.batch_size, 1)
    defaults = dataclasses.asdict(base) | dict(max_steps=steps, device=args.device,
                                               checkpoint_dir=str(args.out or "runs/detect"))
    # The preset, then the yaml file, then key=value overrides, later ones winning (JSON is YAML).
    from_file = yaml.safe_load(args.config.read_text()) or {} if args.config else {}
    config = parse_overrides(TrainConfig, None, [f"{k}={json.dumps(v)}" for k, v in (defaults | from_file).items()]
                             + list(args.overrides))
    val_set = _dataset(args, args.val_data, train=False) if args.val_data or args.data is None else None
    run = task.train_detector(args.model, train_set, config, val_set=val_set, num_classes=args.num_classes,
                              amp=args.amp, channels_last=args.channels_last)
    print(json.dumps(run.history[-1], indent=1))
    return 0


def _eval(args: argparse.Namespace) -> int:
    if args.checkpoint is None:
        raise SystemExit("eval needs --checkpoint runs/detect/ckpt-XXXXXXXX.pt")
    state = load_checkpoint(args.checkpoint)
    name = state.get("model_name") or args.model
    config = state.get("model_config") or {}
    model = models.create(name, **{k: v for k, v in config.items() if k in ("num_classes", "depth", "width")})
    load_checkpoint(args.checkpoint, model, model_name=name)
    model.to(args.device)
    out = task.evaluate_detector(model, _dataset(args, args.data, train=False), device=args.device)
    fps = images_per_second(model, tuple(args.size), batch_size=1, device=args.device)
    result = {k: out[k] for k in ("map50", "map50_95", "precision", "recall")} | {"fps_batch1": fps}
    print(json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in result.items()}, indent=1))
    return 0


def _ablation(args: argparse.Namespace) -> int:
    size = tuple(args.size) if args.size != [640, 640] else ablation.AblationConfig.image_size
    variants = tuple("" if v == "plain" else f"-{v}" for v in args.variants)
    cfg = dataclasses.replace(ablation.AblationConfig(), variants=variants, seeds=tuple(args.seeds),
                              steps=args.steps, batch_size=args.batch_size, size_letter=args.size_letter,
                              width=args.width, image_size=size, train_frames=args.train_frames,
                              val_frames=args.val_frames)
    command = "python -m thesislib " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["detect"] else None
    report = ablation.run_ablation(cfg, out=args.out or "results/detection_ablation.json", progress=True,
                                   command=command)
    for row in ablation.summary_rows(report):
        print(row)
    return 0


def main(args: argparse.Namespace) -> int:
    return {"train": _train, "eval": _eval, "ablation": _ablation}[args.action](args)
