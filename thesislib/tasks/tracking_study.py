"""The tracking chapter's longer experiment: the multi-vehicle tracker with detectors and a
SiamRPN trained past what the page's time budget allows (thesis §3.1.3, §4.2.3, Table 4.8).

Notebook 03 trains its detectors for 400 steps and its SiamRPN for 40 (at a constant rate),
on two CPU cores. This study runs the page's pipeline, with the same data, models and code,
at a budget the page cannot afford (and the SiamRPN with warm-up and cosine decay), and on
more held-out drives, so the chapter can show what the tracker does when its detector and
its SiamRPN are better trained:

1. SynthRoad frames written as a KITTI object dataset (``data.detection.synthroad_detection``);
   each detector of ``detectors`` trained on them for ``steps`` (the detection chapter's
   warm-up and cosine decay);
2. a SiamRPN trained on template/search pairs cut from the training drives for
   ``siam_steps``, with its one-pass precision and success beside the first-box baseline,
   and its loss (Eq. 3.31) on pairs cut from the held-out drives beside that of the same
   network at initialisation and of the uninformed predictor (``tasks.tracking.evaluate_siamrpn``);
3. each detector's confidence threshold chosen by MOTA on the training drives (association
   alone, the default ``1 - IoU`` cost), then association alone and detector + SiamRPN +
   Hungarian on ``test_drives`` held-out drives, once per association cost of ``costs``
   (the same detections and threshold, so the rows of one detector differ in the cost only).
   Every row holds the overlap MOTP (Table 4.8's) and Eq. 3.38's (``MOTP_eq338``, pixels).

``python -m thesislib track study --out results/tracking_study.json`` writes the report
(``thesislib.study.Report`` ``"tracking"``: one run per detector, rewritten after each and
resumed with the same config; the SiamRPN's own evaluation, shared by every run, is its
``common`` part).
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch

from thesislib import study, utils
from thesislib.data.detection import synthroad_detection
from thesislib.data.tracking import SiamPairDataset, drive_truth
from thesislib.engine import TrainConfig
from thesislib.models.siamrpn import SiamRPNConfig
from thesislib.tasks import detection as detection_task
from thesislib.tasks import tracking as task
from thesislib.tracking.multi import COSTS

__all__ = ["STUDY", "TrackingStudy", "run_study"]

#: The study's name in its results file (``study.load(path, study=STUDY)``).
STUDY = "tracking"
_METRICS = ("MOTA", "MOTP", "MOTP_eq338", "IDF1", "FP", "FN", "IDSW", "FM", "MT", "ML", "num_objects",
            "num_unique_objects")
_PAIRS = 64  # held-out pairs the SiamRPN's loss is measured on


@dataclass(frozen=True)
class TrackingStudy(study.Budget, task.HeldOutDrives):
    """The study's settings; the data settings are notebook 03's. The budget fields
    (:class:`~thesislib.study.Budget`) are the detectors': five times the page's 400 steps,
    with the YOLO chapters' Adam beta1 0.937 (YOLOv5's momentum).

    Attributes:
        detectors, width: the detectors (Table 4.8's two) at a CPU width multiple.
        size: ``(H, W)`` of frames and detector input.
        train_frames, val_frames: SynthRoad frames for the detectors.
        train_drives, test_drives, drive_frames: SynthRoad drives (``tasks.tracking.HeldOutDrives``,
            as on the page).
        conf_grid: detector thresholds tried on the training drives.
        siam, siam_steps, siam_batch, siam_lr: the SiamRPN's size overrides and training
            (the thesis' Adam, ``tasks.tracking.THESIS_TRAIN``, with a tenth of the steps of
            warm-up and a cosine decay to 5 %).
        costs: association costs (``tracking.multi.COSTS``); the first names the rows
            ``"association only"`` and ``"SiamRPN + Hungarian"``, the others add
            ``", <cost>"``.
        seed: the data's, the detectors' and the SiamRPN's.
    """

    steps: int = 2000
    betas: tuple[float, float] = (0.937, 0.999)
    detectors: tuple[str, ...] = ("yolov5n-cbam-tr", "yolov5n-cbam")
    width: float = 0.125
    size: tuple[int, int] = (128, 416)
    train_frames: int = 256
    val_frames: int = 32
    train_drives: int = 3
    conf_grid: tuple[float, ...] = (0.3, 0.4, 0.5, 0.6, 0.7)
    siam: tuple[tuple[str, float], ...] = (("width", 0.125), ("template_size", 111), ("search_size", 175))
    siam_steps: int = 600
    siam_batch: int = 16
    siam_lr: float = 3e-3
    costs: tuple[str, ...] = ("iou", "centre-distance")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("size", "detectors", "conf_grid", "costs"):  # yaml and JSON give lists
            object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "siam", tuple(tuple(pair) for pair in self.siam))
        if not self.costs or any(c not in COSTS for c in self.costs):
            raise ValueError(f"costs must name some of {COSTS}, got {self.costs}")

    def siam_train_config(self, **engine) -> TrainConfig:
        """The SiamRPN's engine config: the thesis' Adam (``tasks.tracking.THESIS_TRAIN``'s
        optimiser and betas) at ``siam_lr`` for ``siam_steps`` of ``siam_batch`` pairs."""
        budget = study.Budget(steps=self.siam_steps, batch_size=self.siam_batch, optimizer=task.THESIS_TRAIN.optimizer,
                              lr=self.siam_lr, betas=task.THESIS_TRAIN.betas, lr_schedule="cosine",
                              warmup_fraction=0.1, final_lr_ratio=0.05)
        return budget.train_config(self.seed, **engine)


def _train_siamrpn(cfg: TrackingStudy, train_drives, test_drives, progress: bool) -> tuple[torch.nn.Module, dict]:
    """The study's SiamRPN, trained on pairs from the training drives, and its evaluation on the held-out ones."""
    siam = dict(cfg.siam)
    pairs = SiamPairDataset(train_drives, SiamRPNConfig(**siam), num_pairs=cfg.siam_steps * cfg.siam_batch,
                            seed=cfg.seed)
    model = task.train_siamrpn(pairs, cfg.siam_train_config(progress=progress), **siam).model.cpu()
    evaluation = task.evaluate_siamrpn(model, test_drives, drive_truth(test_drives, cfg.size[0]), num_pairs=_PAIRS,
                                       seed=cfg.seed, initial=task.initial_siamrpn(cfg.seed, **siam))
    return model, evaluation


@study.deterministic
def run_study(cfg: TrackingStudy = TrackingStudy(), out: str | Path | None = None, progress: bool = False,
              command: str | None = None) -> dict:
    """Train, choose thresholds, track and score (module docstring); write ``out`` (JSON).

    Returns:
        The report (``study.Report``): ``common`` ``{"siamrpn_ope": {"siamrpn" | "first box
        kept": {precision_at_20, success_auc, vehicles}}, "siamrpn_pair_loss": {"trained",
        "at initialisation", "uninformed": {loss, cls, loc}, "pairs"}}``; ``runs``
        ``[{detector, steps, map50, conf_threshold, train_mota, rows: {"association only" |
        "SiamRPN + Hungarian" (| "..., centre-distance"): CLEAR-MOT}, code}, ...]``.
    """
    report = study.Report(STUDY, cfg, out, key=("detector",), command=command)
    size = cfg.size
    train_drives, test_drives = cfg.drives(cfg.train_drives)
    train_truth, test_truth = drive_truth(train_drives, size[0]), drive_truth(test_drives, size[0])
    utils.seed_everything(cfg.seed)
    siamrpn, evaluation = _train_siamrpn(cfg, train_drives, test_drives, progress)
    report.set_common(siamrpn_ope=evaluation["ope"], siamrpn_pair_loss=evaluation["pair_loss"])
    with tempfile.TemporaryDirectory() as tmp:
        # the training set is read steps x batch / frames times: decode it once
        train_set, val_set = synthroad_detection(tmp, size, cfg.train_frames, cfg.val_frames, seed=cfg.seed,
                                                 cache=True)
        for name in cfg.detectors:
            if report.done(detector=name):
                continue
            run = detection_task.train_detector(name, train_set, cfg.train_config(cfg.seed, progress=progress),
                                                width=cfg.width)
            model = run.model.cpu().eval()
            detector = task.ModelDetector(model, size, conf_threshold=min(cfg.conf_grid))
            with torch.inference_mode():
                on_train = [[detector(f.image) for f in d] for d in train_drives]
                on_test = [[detector(f.image) for f in d] for d in test_drives]
            conf, train_motas = task.choose_conf_threshold(train_drives, on_train, train_truth, cfg.conf_grid)
            rows = {}
            for cost in cfg.costs:
                suffix = "" if cost == cfg.costs[0] else f", {cost}"
                for row, tracker in [("association only", None), ("SiamRPN + Hungarian", siamrpn)]:
                    hyps = task.track_drives(test_drives, task.above_score(on_test, conf), tracker, cost=cost)
                    scores = task.evaluate_tracking([g for g, _ in test_truth], hyps, [i for _, i in test_truth])
                    rows[row + suffix] = {k: scores[k] for k in _METRICS}
            report.add({"detector": name, "steps": cfg.steps, "map50": detection_task.evaluate_detector(
                model, val_set)["map50"], "conf_threshold": conf, "train_mota": train_motas, "rows": rows})
    return report.write()
