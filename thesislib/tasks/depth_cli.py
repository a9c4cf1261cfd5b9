"""``python -m thesislib depth train|eval|study``: chapter 3 at full scale (thesis §4.1.2, §4.2.2).

Each verb is driven by one dataclass (``--config run.yaml key=value ...``; ``--help`` lists
its fields with their defaults):

* ``depth train [--data PATH [--format F]] [--out DIR]`` (:class:`~thesislib.tasks.depth.DepthTrainConfig`,
  the thesis' settings by default) trains on real KITTI depth or, without ``--data``, on
  SynthRoad, and writes the engine's checkpoints to ``DIR``. The ``--format`` of a KITTI
  folder: ``folders`` (``rgb/`` + ``depth/`` 16-bit PNGs), ``kitti-object`` (a KITTI object
  root, ``training/velodyne`` projected) or ``eigen-split`` (the raw images' root for the
  BTS-style list ``data.split_file`` whose depth lives under ``data.depth_root``); ``auto``
  picks ``eigen-split`` when a split file is given, ``folders`` when ``rgb/`` exists, else
  ``kitti-object``.
* ``depth eval --checkpoint CKPT [--data PATH [--format F]]`` (:class:`DepthEvalConfig`)
  rebuilds the model from the checkpoint (``models.load``) and prints the KITTI metrics
  averaged per image (Garg crop by default, 80 m cap); without ``--data``, on SynthRoad's
  held-out frames.
* ``depth study --out results/depth_ablation.json`` (:class:`~thesislib.tasks.depth_study.DepthStudy`)
  runs the seeds × models × steps sweep on SynthRoad that the chapter's tables show; started
  again, it skips the runs already in the file.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from thesislib import models
from thesislib.config import ConfigError, Verb, check_choice
from thesislib.data import depth as depth_data
from thesislib.tasks import depth as task
from thesislib.tasks import depth_study

__all__ = ["FORMATS", "VERBS", "DepthEvalConfig"]

#: The layouts ``--format`` picks between (module docstring).
FORMATS = ("auto", "folders", "kitti-object", "eigen-split")
#: The crops the KITTI literature scores with (``metrics.depth``), and none.
CROPS = ("garg", "eigen", None)


@dataclass(frozen=True)
class DepthEvalConfig:
    """What ``depth eval`` scores with; the model comes from the checkpoint.

    Attributes:
        size: network input (H, W), multiples of 32: the size the model was trained at.
        crop: ``"garg"``, ``"eigen"`` or ``None`` (the whole frame).
        max_depth: the evaluation cap in metres. median_scaling: scale each prediction by
            the ratio of medians (for scale-ambiguous models).
        data: the frames (SynthRoad's held-out ones without ``--data``).
    """

    size: tuple[int, int] = (320, 1024)
    crop: str | None = "garg"
    max_depth: float = 80.0
    median_scaling: bool = False
    data: task.DepthData = task.DepthData()

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", tuple(self.size))
        check_choice("crop", self.crop, CROPS, "a KITTI crop")


def _data_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, default=None, help="a KITTI depth folder (default: SynthRoad)")
    parser.add_argument("--format", default="auto", choices=FORMATS, help="the layout of --data")


def _kitti(args: argparse.Namespace, data: task.DepthData, size, depth_size=None):
    """The KITTI frames under ``--data`` in the ``--format`` layout (module docstring)."""
    if not args.data.is_dir():
        raise ConfigError(f"--data {args.data}: no such folder")
    layout = args.format
    if layout == "auto":
        layout = ("eigen-split" if data.split_file is not None
                  else "folders" if (args.data / "rgb").is_dir() else "kitti-object")
    if layout == "eigen-split":
        if data.split_file is None or data.depth_root is None:
            raise ConfigError("--format eigen-split needs data.split_file and data.depth_root "
                              "(the folder the split's depth paths are relative to)")
        pairs = depth_data.pairs_from_split_file(Path(data.split_file), args.data, Path(data.depth_root))
        return depth_data.DepthPairs(pairs, size, depth_size)
    if layout == "folders":
        return depth_data.DepthPairs(depth_data.pairs_from_folders(args.data), size, depth_size)
    return depth_data.KittiLidarDepth(args.data, size)


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    _data_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("runs/depth"), help="checkpoint folder")


def _train(config: task.DepthTrainConfig, args: argparse.Namespace) -> int:
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, checkpoint_dir=str(args.out)))
    if args.data is None:
        train_set, test_set = task.synthroad_splits(config.size, config.data.n_train, config.data.n_test,
                                                    config.train.seed)
    else:  # training compares at the input size: resize the sparse ground truth with it
        train_set, test_set = _kitti(args, config.data, config.size, depth_size=config.size), None
    model, _, seconds = task.train(config, train_set, test_set)
    print(f"trained {config.model} for {config.train.max_steps} steps in {seconds:.0f} s wall; "
          f"checkpoints in {args.out}")
    if test_set is not None:
        print(json.dumps({k: round(v, 4) for k, v in task.evaluate(model, test_set)[0].items()}))
    return 0


def _eval_arguments(parser: argparse.ArgumentParser) -> None:
    _data_arguments(parser)
    parser.add_argument("--checkpoint", type=Path, required=True, help="a checkpoint written by depth train")


def _eval(config: DepthEvalConfig, args: argparse.Namespace) -> int:
    model = models.load(args.checkpoint, task="depth")
    if args.data is None:  # the frames after the training ones: scenes never trained on
        dataset = depth_data.synthroad_depth(config.size, config.data.n_test, start=config.data.n_train)
    else:
        dataset = _kitti(args, config.data, config.size)
    means, acc = task.evaluate(model, dataset, crop=config.crop, max_depth=config.max_depth,
                               median_scaling=config.median_scaling)
    print(json.dumps({"images": len(acc.per_image), "skipped": acc.skipped,
                      **{k: round(v, 4) for k, v in means.items()}}))
    return 0


def _study_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("results/depth_ablation.json"), help="results file")


def _study(config: depth_study.DepthStudy, args: argparse.Namespace) -> int:
    depth_study.run_study(config, args.out)
    print(f"wrote {args.out}")
    return 0


VERBS = [
    Verb("train", "train a depth network (the thesis' settings by default)", _train, task.DepthTrainConfig,
         _train_arguments),
    Verb("eval", "KITTI metrics of a checkpoint", _eval, DepthEvalConfig, _eval_arguments),
    Verb("study", "the seeds x models x steps sweep behind the chapter's tables", _study, depth_study.DepthStudy,
         _study_arguments),
]
