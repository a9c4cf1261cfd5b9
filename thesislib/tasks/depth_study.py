"""Chapter 3's study: the seeds × models × budgets sweep behind the chapter's Table 4.5/4.6
analogues (§4.2.2): every model with every seed on the same SynthRoad frames, the held-out
frames scored every ``eval_every`` steps.

``python -m thesislib depth study --out results/depth_ablation.json`` runs it; the file is a
``thesislib.study`` report (study :data:`STUDY`), read back with ``study.load(path,
study=STUDY)``, summarised per step by :func:`summarize` and compared seed by seed by
:func:`paired_gaps`. Training and evaluation are ``tasks.depth``'s.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thesislib import models, study, utils
from thesislib.config import check_choice
from thesislib.metrics.depth import DEPTH_METRICS
from thesislib.tasks import depth as task

__all__ = ["PROTOCOL", "STUDY", "DepthStudy", "evaluation_rows", "paired_gaps", "run_study", "summarize"]

#: The study's name in its results file (``study.load(path, study=STUDY)``).
STUDY = "depth"


@dataclass(frozen=True)
class DepthStudy(study.Budget):
    """The seeds × models × budgets sweep behind the chapter's Table 4.5/4.6 analogues: every
    model with every seed on the same SynthRoad frames, the held-out frames scored every
    ``eval_every`` steps (Table 4.5's "epochs" at our scale). Defaults: the results file's
    CPU run (Adam, lr 2e-3 warmed up over 5 % of the steps, then a cosine to 5 %)."""

    models: tuple[str, ...] = ("swin-depth-n", "swin-depth-n-skips", "densedepth-n")
    seeds: tuple[int, ...] = (0, 1, 2)
    steps: int = 2400
    eval_every: int = 600
    size: tuple[int, int] = (64, 224)
    n_train: int = 800
    n_test: int = 30
    batch_size: int = 4
    lr: float = 2e-3
    loss: str = "log_l1"
    lr_schedule: str = "cosine"
    warmup_fraction: float = 0.05
    final_lr_ratio: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("models", "seeds", "size"):  # yaml and JSON give lists
            object.__setattr__(self, name, tuple(getattr(self, name)))
        for name in self.models:
            check_choice("models", name, models.available(task="depth"), "a depth model")

    def run_config(self, model: str, seed: int, checkpoint_dir: str | None = None, progress: bool = False
                   ) -> task.DepthTrainConfig:
        """The run of ``model`` with ``seed`` under this budget (:meth:`Budget.train_config`):
        a history row at every evaluation (``log_every`` divides ``eval_every``), one
        checkpoint at the end, resumed from ``checkpoint_dir`` when given."""
        engine = self.train_config(seed, eval_every=self.eval_every,
                                   log_every=math.gcd(self.eval_every or self.steps, 10),
                                   checkpoint_dir=checkpoint_dir, checkpoint_every=max(self.steps, 1),
                                   resume=checkpoint_dir is not None, progress=progress)
        return task.DepthTrainConfig(model=model, size=self.size, loss=self.loss,
                                     data=task.DepthData(n_train=self.n_train, n_test=self.n_test),
                                     train=task.ThesisTrainConfig(**dataclasses.asdict(engine)))  # every field set here


#: The evaluation protocol of every score in the results file (:func:`evaluate`'s defaults).
PROTOCOL = dict(min_depth=1e-3, max_depth=80.0, crop=None)


@study.deterministic
def run_study(cfg: DepthStudy = DepthStudy(), out: str | Path | None = None, progress: bool = False) -> dict[str, Any]:
    """Train every model with every seed (:class:`DepthStudy`) and write the results file
    (``thesislib.study``): one run per (model, seed) holding its ``evaluations``, one per
    evaluated step (step, epoch, train_loss and the KITTI metrics); the models' parameter
    counts, the data and the protocol in ``common``. Started again, it skips finished runs."""
    report = study.Report(STUDY, cfg, out, key=("model", "seed"))
    train_set, test_set = task.synthroad_splits(cfg.size, cfg.n_train, cfg.n_test)
    report.set_common(parameters={name: utils.count_parameters(models.create(name)) for name in cfg.models},
                      data="SynthRoad(seed=0)", protocol=PROTOCOL)
    for name in cfg.models:
        for seed in cfg.seeds:
            if report.done(model=name, seed=seed):
                continue
            model, history, seconds = task.train(cfg.run_config(name, seed, progress=progress), train_set, test_set)
            evaluations = [{"step": row["step"], "epoch": row["step"] * cfg.batch_size / cfg.n_train,
                            "train_loss": row.get("loss"), **{k: row[f"eval_{k}"] for k in DEPTH_METRICS}}
                           for row in history if "eval_abs_rel" in row]
            report.add({"model": name, "seed": seed, "seconds": seconds, "evaluations": evaluations})
            print(f"{name} seed {seed}: abs_rel {evaluations[-1]['abs_rel']:.3f} ({seconds:.0f} s wall)", flush=True)
    return report.as_dict()


def evaluation_rows(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per evaluated step of every run: ``{"model", "seed", "step", "epoch", ...}``."""
    return [{"model": run["model"], "seed": run["seed"], **row} for run in runs for row in run["evaluations"]]


def summarize(runs: list[dict[str, Any]]) -> dict[tuple[str, int], dict[str, study.Spread]]:
    """Per (model, step): every metric's mean and sample standard deviation over seeds
    (``study.summarize``); a row without a training loss is left out of that column."""
    return study.summarize(evaluation_rows(runs), by=("model", "step"), metrics=("train_loss",) + DEPTH_METRICS)


def paired_gaps(runs: list[dict[str, Any]], model: str, reference: str, metric: str = "abs_rel"
                ) -> dict[int, study.Gap]:
    """Per step both were evaluated at, ``model``'s ``metric`` minus ``reference``'s over the
    seeds both ran (the same seed gives both the same frames in the same order; ``study.compare``).

    A negative gap in abs_rel means ``model`` errs less; ``Gap.beyond`` is the book's one rule.
    """
    rows = evaluation_rows(runs)
    steps = sorted({r["step"] for r in rows if r["model"] == model} & {r["step"] for r in rows if r["model"] == reference})
    if not steps:
        raise ValueError(f"no step where both {model!r} and {reference!r} were evaluated")
    return {step: study.compare(rows, metric, a={"model": model, "step": step}, b={"model": reference, "step": step})
            for step in steps}
