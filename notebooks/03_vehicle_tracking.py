# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.7
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Multi-vehicle tracking: SiamRPN trackers, Hungarian association, CLEAR-MOT
#
# The thesis turns the single-object tracker SiamRPN into a multi-vehicle tracker (§3.1.3,
# Fig. 3.7): YOLOv5-CBAM-Transformer detects every vehicle in each frame, a SiamRPN tracker
# follows each track, and the Hungarian algorithm assigns detections to tracks; unmatched
# detections start tracks, and tracks unmatched for some frames end. Table 4.8 reports
# MOTA 38.9 % and MOTP 76.7 % for the proposed system on the thesis' Auckland recordings.
#
# After this notebook you can
#
# * follow the six steps of the Hungarian algorithm on a small cost matrix, and check that it
#   finds the optimum that `scipy.optimize.linear_sum_assignment` finds;
# * compute CLEAR-MOT (MOTA Eq. 3.37, MOTP Eq. 3.38, MT, ML, FP, FN, FM, IDSW) and reproduce the
#   published MOTChallenge values, knowing where py-motmetrics and TrackEval differ;
# * train a CPU-sized SiamRPN on template/search pairs cut from SynthRoad drives and read its
#   response map and its precision and success curves (Figs. 4.12–4.13);
# * run the whole tracker on held-out drives with the chapter's detector, with and without the
#   Siamese step, and on real KITTI trajectories; read a Table 4.8 analogue.

# %% tags=["parameters"]
# Parameters: the defaults train a small SiamRPN and detectors on SynthRoad in a few CPU
# minutes. FULL selects the thesis' settings (SiamRPN-AlexNet at full width and 127/255 crops,
# yolov5s detectors at 640, Adam lr 1e-4) and the KITTI tracking labels at
# $THESISLIB_KITTI_TRACKING_ROOT (or DATA); run it on a GPU.
FULL = False
SEED = 0
DATA = None  # KITTI tracking root; None: the bundled KITTI tracking labels
SIZE = (384, 1248) if FULL else (128, 416)  # (H, W) of frames and detector input
SIAM = dict(width=1.0) if FULL else dict(width=0.125, template_size=111, search_size=175)
SIAM_STEPS, SIAM_BATCH = (20000, 16) if FULL else (40, 16)
SIAM_LR = 1e-4 if FULL else 2e-3  # the thesis' Adam rate; a larger one for the short CPU run
DETECTORS = ("yolov5s-cbam-tr", "yolov5s-cbam") if FULL else ("yolov5n-cbam-tr", "yolov5n-cbam")
DET_WIDTH = None if FULL else 0.125  # a CPU-sized width multiple
DET_STEPS, DET_LR, N_DET_TRAIN = (150 * 140, 1e-4, 2250) if FULL else (400, 3e-3, 256)
CONF_GRID = (0.3, 0.4, 0.5, 0.6, 0.7)  # detector thresholds tried on the training drives
DET_SCHEDULE = dict() if FULL else dict(lr_schedule="cosine", warmup_steps=DET_STEPS // 10, final_lr_ratio=0.05)
N_TRAIN_DRIVES, N_TEST_DRIVES, DRIVE_FRAMES = (40, 10, 100) if FULL else (3, 2, 40)
STUDY = "../results/tracking_study.json"  # written by `python -m thesislib track study`

# %%
import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.optimize
import torch
from IPython.display import Image

from thesislib import models, utils, viz, viz_tracking
from thesislib.data import SynthRoad, mot, sample_path
from thesislib.data.detection import DetectionDataset
from thesislib.data.kitti_labels import read_tracking_labels
from thesislib.metrics import clear_mot, ope_curves
from thesislib.models.siamrpn import SiamRPNConfig
from thesislib.tasks import detection as detection_task
from thesislib.tasks import tracking as task
from thesislib.tracking import SiamRPNTracker, hungarian
from thesislib.tracking.hungarian import format_step

utils.seed_everything(SEED)
utils.set_deterministic(True, threads=utils.default_threads())
workdir = Path(tempfile.mkdtemp(prefix="thesislib_track_"))

# %% [markdown]
# ## The Hungarian algorithm, step by step (§3.1.3)
#
# Association is an assignment problem: given the cost $c_{ij}$ of giving detection $j$ to
# track $i$, find the one-to-one pairing of least total cost. The thesis solves it with the
# Hungarian method (Kuhn 1955, Munkres 1957) in six steps: subtract each row's minimum (1),
# stop if an assignment of zeros exists (2), subtract each column's minimum (3), cover every
# zero with the fewest lines (4), stop when there are as many lines as the matrix order (5),
# else subtract the smallest uncovered value from the uncovered rows, add it to the covered
# columns and go back to step 4 (6). `tracking.hungarian` is that algorithm written to be
# read; its `trace` argument prints each step (`*` a starred zero, the chosen assignment so
# far; `x` a covered row or column):

# %%
cost = np.array([[7.0, 6, 3, 3], [6, 9, 2, 4], [6, 8, 2, 3], [4, 6, 7, 7]])
rows, cols = hungarian(cost, trace=lambda *state: print(format_step(*state)))
print("assignment:", list(zip(rows.tolist(), cols.tolist())), "total", cost[rows, cols].sum())
ref_rows, ref_cols = scipy.optimize.linear_sum_assignment(cost)
assert cost[rows, cols].sum() == cost[ref_rows, ref_cols].sum()

# %% [markdown]
# On random square and rectangular matrices, with ties (small integers) and large values,
# it reaches scipy's optimal total every time (the two may pick different assignments of
# equal cost where there are ties). The tracker could call either; it calls this one.

# %%
rng = np.random.default_rng(SEED)
trials, agree = 0, 0
for shape in [(5, 5), (8, 8), (6, 9), (9, 4), (20, 20), (15, 30)]:
    for kind in ("uniform", "ties", "large"):
        for _ in range(10):
            c = {"uniform": rng.random(shape), "ties": rng.integers(0, 3, shape).astype(float),
                 "large": rng.random(shape) * 1e9}[kind]
            r, k = hungarian(c)
            r_ref, k_ref = scipy.optimize.linear_sum_assignment(c)
            trials += 1
            agree += bool(np.isclose(c[r, k].sum(), c[r_ref, k_ref].sum(), rtol=1e-12, atol=0))
print(f"optimal total equal to scipy's on {agree} of {trials} matrices")
assert agree == trials

# %% [markdown]
# How their running time grows with the matrix order: the readable version does $O(n)$
# augmentations, each with NumPy scans of the whole matrix, while scipy's is compiled
# (a shortest-augmenting-path variant, Crouse 2016). A tracker's matrices are small
# (tracks × detections in one frame), where both take well under a millisecond per frame.

# %%
sizes, seconds = [4, 8, 16, 32, 64], {"tracking.hungarian (six steps)": [], "scipy linear_sum_assignment": []}
for n in sizes:
    c = np.random.default_rng(n).random((n, n))
    for name, solve in zip(seconds, (hungarian, scipy.optimize.linear_sum_assignment)):
        repeats = max(1, 256 // n)
        start = time.perf_counter()
        for _ in range(repeats):
            solve(c)
        seconds[name].append((time.perf_counter() - start) / repeats)
_ = viz_tracking.plot_solver_times(sizes, seconds)

# %% [markdown]
# ## CLEAR-MOT metrics (§3.2.2, Eq. 3.37–3.38)
#
# $$\mathrm{MOTA} = 1 - \frac{FN + FP + ID_{sw}}{\text{number of ground-truth boxes}}, \qquad
#   \mathrm{MOTP} = \frac{1}{N_{match}} \sum_{i=1}^{N_{match}} d_i .$$
#
# Frame by frame an object keeps the hypothesis it was matched to while that still overlaps
# it (IoU ≥ 0.5); the rest are matched by a minimum-cost assignment; a match to a different
# hypothesis than last time is an identity switch. The thesis writes $d_i$ as a distance; the
# MOTChallenge devkit and Table 4.8 (higher is better) use the overlap, so `MOTP` here is the
# mean IoU of the matches, and `MOTP_distance` is py-motmetrics' $1 -$ IoU. MT and ML are
# objects matched in at least 80 % and below 20 % of their frames.
#
# The test files are py-motmetrics' TUD-Campus and TUD-Stadtmitte (MOT15 ground truth and a
# tracker's output), with the values py-motmetrics and the MOTChallenge Matlab devkit publish:

# %%
import json

expected = json.loads(sample_path("mot_motmetrics", "expected_metrics.json").read_text())
print(f"{'sequence':<15}{'':>10}{'MOTA':>8}{'MOTP':>7}{'FP':>5}{'FN':>5}{'IDSW':>5}{'FM':>4}{'MT':>4}{'ML':>4}{'IDF1':>7}")
for name in ("TUD-Campus", "TUD-Stadtmitte"):
    gt = mot.read_mot(sample_path("mot_motmetrics", name, "gt.txt"))
    r = clear_mot(gt, mot.read_mot(sample_path("mot_motmetrics", name, "test.txt")))
    pub = dict(zip(expected["columns"], expected[name]))
    dev = expected["motchallenge_matlab_devkit_reference_from_motmetrics_README"][name]
    print(f"{name:<15}{'ours':>10}{r['MOTA']:>8.4f}{r['MOTP']:>7.3f}{r['FP']:>5}{r['FN']:>5}{r['IDSW']:>5}"
          f"{r['FM']:>4}{r['MT']:>4}{r['ML']:>4}{r['IDF1']:>7.3f}")
    print(f"{'':<15}{'motmetrics':>10}{pub['mota']:>8.4f}{1 - pub['motp']:>7.3f}{pub['num_false_positives']:>5}"
          f"{pub['num_misses']:>5}{pub['num_switches']:>5}{pub['num_fragmentations']:>4}"
          f"{pub['mostly_tracked']:>4}{pub['mostly_lost']:>4}{pub['idf1']:>7.3f}")
    print(f"{'':<15}{'devkit':>10}{dev['MOTA'] / 100:>8.3f}{dev['MOTP'] / 100:>7.3f}{dev['FP']:>5}{dev['FN']:>5}"
          f"{dev['IDs']:>5}{dev['FM']:>4}{dev['MT']:>4}{dev['ML']:>4}{dev['IDF1'] / 100:>7.3f}")
    assert round(r["MOTA"], 6) == round(pub["mota"], 6) and r["IDSW"] == pub["num_switches"]

# %% [markdown]
# Every count agrees with both references (py-motmetrics' MOTP column is shown as
# $1 -$ its distance). Where the implementations *can* differ, and what `clear_mot` follows:
#
# * **MOTP**: py-motmetrics reports the mean distance $1 -$ IoU (lower is better), the devkit
#   and TrackEval the mean IoU. `MOTP` is the IoU (Table 4.8's convention).
# * **MT**: py-motmetrics counts an object mostly tracked at ≥ 80 % of its frames, TrackEval
#   at > 80 %; ours is ≥ (py-motmetrics), so it can report one MT more than TrackEval.
# * **IDSW**: counted against the object's last matched hypothesis however long ago
#   (py-motmetrics and TrackEval); the Matlab devkit compares with the previous frame only.
#
# `tests/test_tracking_metrics.py` also checks FP, FN, IDSW exactly and MOTA to $10^{-6}$
# against py-motmetrics' accumulator on random sequences neither has seen.
#
# ## The data: SynthRoad drives
#
# Tracking needs sequences with persistent identities. `SynthRoad.sequence` renders drives
# at 10 Hz in which vehicles keep their track ids while they move, change lanes, enter,
# leave and occlude each other. Training drives (for SiamRPN) and held-out drives (for every
# number below) have different seeds, so different roads and traffic.

# %%
train_drives = [SynthRoad(seed=SEED + 10 + s, size=SIZE).sequence(DRIVE_FRAMES) for s in range(N_TRAIN_DRIVES)]
test_drives = [SynthRoad(seed=SEED + 100 + s, size=SIZE).sequence(DRIVE_FRAMES) for s in range(N_TEST_DRIVES)]
# evaluated vehicles: KITTI's "moderate" height (25 of 375 rows), at most half hidden, 30 % truncated
evaluated = dict(min_height=0.067 * SIZE[0], max_occlusion=0.5, max_truncation=0.3)
truth = [task.frames_to_mot(drive, **evaluated) for drive in test_drives]
print(f"{len(train_drives)} training and {len(test_drives)} held-out drives of {DRIVE_FRAMES} frames; held out: "
      f"{sum(len(g) for g, _ in truth)} evaluated boxes of {sum(len(np.unique(g[:, 1])) for g, _ in truth)} vehicles, "
      f"{sum(len(i) for _, i in truth)} ignored (smaller, hidden or truncated)")
drive, (gt0, _) = test_drives[0], truth[0]
shown = [0, DRIVE_FRAMES // 3, 2 * DRIVE_FRAMES // 3]
_ = viz.show_strip([viz_tracking.draw_tracks(drive[t].image, gt0[gt0[:, 0] == t + 1]) for t in shown],
                            [f"held-out drive, frame {t + 1}: ground-truth ids" for t in shown])

# %% [markdown]
# ## SiamRPN: a Siamese region-proposal tracker (§2.4, §3.1.3, Eq. 3.29–3.31)
#
# A shared AlexNet $\varphi$ embeds the template $z$ (the target with context, 127 × 127) and
# the search region $x$ (255 × 255). The up-channel RPN turns $\varphi(z)$ into $2k$
# classification and $4k$ regression kernels and cross-correlates them with $\varphi(x)$:
#
# $$A^{cls}_{w \times h \times 2k} = [\varphi(x)]_{cls} \star [\varphi(z)]_{cls}, \qquad
#   A^{reg}_{w \times h \times 4k} = [\varphi(x)]_{reg} \star [\varphi(z)]_{reg},$$
#
# a 17 × 17 map of foreground/background scores and box deltas for $k = 5$ anchors
# (ratios 0.33, 0.5, 1, 2, 3) per position. The paper's network and our CPU version
# (an eighth of the channels, 111/175 crops, a 9 × 9 map), counted by the code:

# %%
for name, kwargs in [("siamrpn-alexnet", {}), ("CPU version", SIAM)]:
    net = models.create("siamrpn-alexnet", **kwargs).eval()
    cfg = net.config
    with torch.no_grad():
        cls, loc = net(torch.zeros(1, 3, cfg.template_size, cfg.template_size),
                       torch.zeros(1, 3, cfg.search_size, cfg.search_size))
    print(f"{name:<16}{utils.count_parameters(net):>12,} parameters; z {cfg.template_size}, x {cfg.search_size} "
          f"-> cls {tuple(cls.shape[1:])}, loc {tuple(loc.shape[1:])}")

# %% [markdown]
# ### Training pairs and the loss (Eq. 3.31)
#
# Training is one-shot detection: $\min_W \frac{1}{n}\sum_i \mathcal{L}(\zeta(\varphi(x_i; W);
# \varphi(z_i; W)), \ell_i)$. Pairs are cut from the training drives as pysot cuts them from
# videos: the template around a vehicle in one frame, the search region around the same place
# in a frame up to three steps later, shifted and scaled at random. Anchors with IoU > 0.6 to
# the target are positives, < 0.3 negatives (16 positives of 64 samples at most); the loss is
# the cross-entropy of the sampled anchors plus an L1 loss on the positives' normalised deltas.

# %%
siam_config = SiamRPNConfig(**SIAM)
pairs = task.SiamPairDataset(train_drives, siam_config, num_pairs=SIAM_STEPS * SIAM_BATCH, seed=SEED)
print(f"{len(pairs.candidates)} (vehicle, frame, later frame) candidates; {len(pairs)} pairs drawn")
_ = viz_tracking.show_pairs([pairs[i] for i in range(5)])

# %% [markdown]
# The thesis trains with Adam at $10^{-4}$ (§4.1.3). On two CPU cores we train for only
# `SIAM_STEPS` steps of 16 pairs at a larger rate; `FULL = True` restores the thesis' rate and
# the paper's network.

# %% tags=["nbval-ignore-output"]
siam_train = dataclasses.replace(task.THESIS_TRAIN, max_steps=SIAM_STEPS, batch_size=SIAM_BATCH, lr=SIAM_LR,
                                 seed=SEED, log_every=max(SIAM_STEPS // 15, 1),
                                 device="cuda" if FULL and torch.cuda.is_available() else "cpu")
start = time.perf_counter()
siam_run = task.train_siamrpn(pairs, siam_train, **SIAM)
siamrpn = siam_run.model.cpu()
print(f"SiamRPN trained in {time.perf_counter() - start:.0f} s wall")
losses = [h["loss"] for h in siam_run.history]
print(f"loss {losses[0]:.2f} -> {losses[-1]:.2f}")
if not FULL:  # the margin: results/notebook_variants.json
    utils.assert_bound("SiamRPN loss, last logged / first logged", losses[-1] / losses[0], upper=0.6)
_ = viz_tracking.plot_loss({"SiamRPN (CPU)": siam_run.history})

# %% [markdown]
# ### The response map and the penalties (Eq. 3.32)
#
# While tracking, each frame's search region is cropped around the last position at the
# template's scale. Before the best anchor is picked, SiamRPN re-weights the scores: a
# penalty $e^{-k\,(\max(r/r', r'/r)\,\max(s/s', s'/s) - 1)}$ suppresses large changes of aspect
# ratio $r$ and scale $s$ from the last frame (Eq. 3.32 with pysot's sign and offset,
# $k$ = 0.04), and a cosine window (weight 0.44) suppresses large displacements; the size then
# moves towards the chosen box at a rate of 0.4 × its score. Below: a held-out vehicle two
# frames after the tracker was started on it.

# %% tags=["nbval-ignore-output"]
track_id = int(np.bincount(gt0[:, 1].astype(int)).argmax())  # the vehicle seen longest
frames_of = [t for t in range(len(drive)) if track_id in drive[t].track_ids]
single = SiamRPNTracker(siamrpn)
first = drive[frames_of[0]].boxes[list(drive[frames_of[0]].track_ids).index(track_id)]
single.init(drive[frames_of[0]].image, np.r_[first[:2], first[2:] - first[:2]])
for t in frames_of[1:3]:
    box, score = single.track(drive[t].image)
window = single.window.reshape(siam_config.num_anchors, siam_config.score_size, -1)[0]
chosen = single.last_score_map * (1 - single.window_influence) + window * single.window_influence
_ = viz_tracking.show_response_map(single.template_crop, single.last_search_crop, single.last_raw_score_map, chosen)
print(f"vehicle {track_id}: score {score:.2f} at frame {frames_of[2] + 1}")

# %% [markdown]
# ### One-pass evaluation: precision and success plots (Figs. 4.12–4.13)
#
# The thesis measures the single-object tracker as OTB does: started on a vehicle's first
# box and never corrected, the **precision** at a threshold is the fraction of frames whose
# predicted centre lies within that many pixels of the true one (Fig. 4.12), the **success**
# the fraction whose IoU with the true box exceeds an overlap threshold (Fig. 4.13). We run
# it on every held-out vehicle seen for at least ten frames, and beside it the trivial
# tracker that never moves (the first box kept), the baseline any tracker must beat.

# %% tags=["nbval-ignore-output"]
results_ope = {}
for name, factory in [("SiamRPN (CPU)", lambda: SiamRPNTracker(siamrpn)), ("first box kept", task.StandStill)]:
    predicted, true, vehicles = task.follow_every(factory, test_drives, truth, min_frames=10)
    results_ope[name] = ope_curves(predicted, true)
    print(f"{name:<16} {vehicles} vehicles, {len(true)} frames: precision at 20 px "
          f"{results_ope[name]['precision_at_20']:.3f}, success AUC {results_ope[name]['success_auc']:.3f}")
_ = viz_tracking.plot_ope_curves(results_ope)

# %% [markdown]
# ## The detector (§3.1.3, Table 4.7)
#
# The multi-vehicle tracker starts from the detection chapter's detector. We train it here
# as notebook 02 does, on SynthRoad frames written as a KITTI object dataset and read back
# through the KITTI reader: the proposed YOLOv5-CBAM-Transformer and, for the third row of
# Table 4.8, YOLOv5-CBAM without the Transformer, both at a CPU width, for `DET_STEPS` steps
# with notebook 02's warm-up and cosine decay (few: what a 5-minute page on two cores allows).
# A detector's confidence threshold sets its trade between misses and false alarms, and the
# best one for tracking is not the best for mAP: each detector's threshold is chosen by the
# MOTA it gives on the *training* drives (association only), never on the reported ones.

# %%
synth = SynthRoad(seed=SEED, size=SIZE)
synth.export_kitti(workdir / "train", N_DET_TRAIN)
synth.export_kitti(workdir / "val", 32, start=10**6)
moderate = dict(min_height=0.067 * SIZE[0], max_occlusion=1, max_truncation=0.3)
det_train = DetectionDataset(workdir / "train", SIZE, flip=True, cache=True, **moderate)  # read 25 times: decode once
det_val = DetectionDataset(workdir / "val", SIZE, **moderate)
det_config = dataclasses.replace(detection_task.THESIS_TRAIN, max_steps=DET_STEPS, lr=DET_LR, batch_size=8, **DET_SCHEDULE,
                                 seed=SEED, log_every=max(DET_STEPS // 10, 1),
                                 device="cuda" if FULL and torch.cuda.is_available() else "cpu")
det_width = {} if DET_WIDTH is None else {"width": DET_WIDTH}
detectors = {}
print(f"{len(det_train)} training and {len(det_val)} held-out detector frames; {DET_STEPS} steps per detector")

# %% [markdown]
# One cell per detector, so that no cell runs for long on a slow machine:

# %% tags=["nbval-ignore-output"]
start = time.perf_counter()
run = detection_task.train_detector(DETECTORS[0], det_train, det_config, **det_width)
detectors[DETECTORS[0]] = run.model.cpu().eval()
print(f"{DETECTORS[0]}: trained in {time.perf_counter() - start:.0f} s wall")

# %% tags=["nbval-ignore-output"]
start = time.perf_counter()
run = detection_task.train_detector(DETECTORS[1], det_train, det_config, **det_width)
detectors[DETECTORS[1]] = run.model.cpu().eval()
print(f"{DETECTORS[1]}: trained in {time.perf_counter() - start:.0f} s wall")

# %% tags=["nbval-ignore-output"]
conf, train_truth = {}, [task.frames_to_mot(drive, **evaluated) for drive in train_drives]
for name, model in detectors.items():
    r = detection_task.evaluate_detector(model, det_val)
    print(f"{name}: {utils.count_parameters(model):,} parameters, held-out mAP@0.5 {r['map50']:.3f}, "
          f"P {r['precision']:.3f}, R {r['recall']:.3f}")
    # The operating point for tracking, chosen on the training drives (association only).
    detector = task.ModelDetector(model, SIZE, conf_threshold=min(CONF_GRID))
    on_train = [[detector(f.image) for f in d] for d in train_drives]
    conf[name], motas = task.choose_conf_threshold(train_drives, on_train, train_truth, CONF_GRID)
    print(f"{name}: MOTA on the training drives by threshold", {t: round(m, 3) for t, m in motas.items()},
          f"-> {conf[name]}")

# %% [markdown]
# ## The multi-vehicle tracker (§3.1.3, Fig. 3.7)
#
# `tracking.MultiTracker` runs the thesis' loop each frame: detect; predict every track's box
# (the last box moved on at its last velocity and, with the Siamese step, its SiamRPN
# tracker's box); build the cost $1 - \mathrm{IoU}$ between predictions and detections, gate
# pairs below IoU 0.3 and solve it with `hungarian`; update matched tracks (re-anchoring the
# SiamRPN template on the detection), start a track for each unmatched detection, and end
# tracks unmatched for more than `max_age` = 3 frames. What SiamRPN adds: an unmatched track
# is still reported at its Siamese box while the tracker's score stays ≥ 0.9, bridging
# missed detections. Without it (*association only*) a track is reported only when detected.
#
# Every row below runs on the held-out drives. Besides the trained detectors, *noisy ground
# truth* detections (each box dropped with probability 0.1, corners jittered by 5 % of its
# size, 0.2 false alarms per frame) show the tracker with a detector of known quality.

# %% tags=["nbval-ignore-output"]
detections = {"noisy ground truth": [task.noisy_detections([f.boxes for f in d], SIZE, seed=SEED + k)
                                     for k, d in enumerate(test_drives)]}
for name, model in detectors.items():
    detector = task.ModelDetector(model, SIZE, conf_threshold=conf[name])
    detections[name] = [[detector(f.image) for f in d] for d in test_drives]
gts, ignored = [g for g, _ in truth], [i for _, i in truth]
rows_48, hyps = {}, {}
start = time.perf_counter()
for det_name in detections:
    for siam_name, model in [("association only", None), ("SiamRPN + Hungarian", siamrpn)]:
        if det_name == DETECTORS[1] and model is None:
            continue
        key = f"{det_name} + {siam_name}"
        hyps[key] = task.track_drives(test_drives, detections[det_name], model)
        rows_48[key] = task.evaluate_tracking(gts, hyps[key], ignored)
print(f"tracked {len(rows_48)} configurations in {time.perf_counter() - start:.0f} s wall")

# %% [markdown]
# ## Table 4.8 beside ours
#
# MT and ML are printed as percentages of the vehicles (the thesis' 15.5 and 32.7 read as
# such); FP, FN, FM and IDSW are counts, which depend on the amount of data: the thesis'
# test set has tens of thousands of boxes, ours the two held-out drives above. The thesis
# does not report IDSW.

# %% tags=["nbval-ignore-output"]
print(f"{'system':<58}{'MOTA%':>7}{'MOTP%':>7}{'MT%':>6}{'ML%':>6}{'FP':>6}{'FN':>7}{'FM':>5}{'IDSW':>6}")
for name, (mota, motp, mt, ml, fp, fn, fm) in task.THESIS_TABLE_4_8.items():
    print(f"{'thesis: ' + name:<58}{mota:>7.1f}{motp:>7.1f}{mt:>6.1f}{ml:>6.1f}{fp:>6}{fn:>7}{fm:>5}{'-':>6}")
for name, r in rows_48.items():
    n = r["num_unique_objects"]
    print(f"{'ours: ' + name:<58}{100 * r['MOTA']:>7.1f}{100 * r['MOTP']:>7.1f}{100 * r['MT'] / n:>6.1f}"
          f"{100 * r['ML'] / n:>6.1f}{r['FP']:>6}{r['FN']:>7}{r['FM']:>5}{r['IDSW']:>6}")
print(f"{'DaSiamRPN rows':<58}{'not re-implemented (distractor-aware SiamRPN)':>50}")
# Floors for the tracker with detections of known quality and with the chapter's detector; their
# margins come from the spread over CPU kernels and thread counts (results/notebook_variants.json).
if not FULL:
    utils.assert_bound("MOTA, noisy ground truth + association", rows_48["noisy ground truth + association only"]["MOTA"],
                       lower=0.7)
    utils.assert_bound("MOTA, the chapter's detector + SiamRPN + Hungarian",
                       rows_48[f"{DETECTORS[0]} + SiamRPN + Hungarian"]["MOTA"], lower=0.35)

# %% [markdown]
# ## The same pipeline, trained longer (results file)
#
# The rows above are limited by what a page of a few minutes on two cores can train. The
# script `python -m thesislib track study --out results/tracking_study.json` runs this
# page's pipeline with the same data, models, threshold choice and association, but with
# detectors and a SiamRPN trained longer, the SiamRPN at its own learning rate (the file's
# settings are printed below), and ten held-out drives instead of two (this page's two among
# them), so its scores rest on several times as many boxes (the `boxes` column). Its file,
# read back:

# %%
study = json.loads(Path(STUDY).read_text())
settings = study["config"]
print("from", STUDY, "| command:", study["command"])
print(f"detectors: {settings['steps']} steps; SiamRPN: {settings['siam_steps']} steps at lr {settings['siam_lr']} "
      f"(this page: {DET_STEPS} and {SIAM_STEPS} at {SIAM_LR}); "
      f"{settings['test_drives']} held-out drives of {settings['drive_frames']} frames")
for name, ope in study["siamrpn_ope"].items():
    print(f"{name:<16} {ope['vehicles']} vehicles: precision at 20 px {ope['precision_at_20']:.3f}, "
          f"success AUC {ope['success_auc']:.3f}")
print(f"{'system':<46}{'mAP@0.5':>8}{'conf':>6}{'MOTA%':>7}{'MOTP%':>7}{'FP':>5}{'FN':>5}{'IDSW':>6}{'boxes':>7}")
for run in study["runs"]:
    for row, r in run["rows"].items():
        print(f"{run['detector'] + ' + ' + row:<46}{run['map50']:>8.3f}{run['conf_threshold']:>6}"
              f"{100 * r['MOTA']:>7.1f}{100 * r['MOTP']:>7.1f}{r['FP']:>5}{r['FN']:>5}{r['IDSW']:>6}{r['num_objects']:>7}")
proposed = next(run for run in study["runs"] if run["detector"] == DETECTORS[0])
assert proposed["rows"]["SiamRPN + Hungarian"]["MOTA"] >= 0.7, "MOTA floor of the thesis' system, trained longer"

# %% [markdown]
# ## Real trajectories: KITTI tracking labels with noisy detections
#
# The bundled KITTI tracking labels (six training sequences, real cars and vans with their
# track ids) give real motion: ego-motion, turns, parking cars, occlusions. Only a few of their
# images ship with the library, so the Siamese step cannot run on them, and a detector trained
# on SynthRoad would not carry over (notebook 02); instead the detections are the labels'
# boxes with drop-outs, jitter and false alarms at two noise levels, which exercises the
# association on real trajectories. Evaluation follows KITTI's devkit: cars and vans at least
# 25 px tall with occlusion ≤ 2 and truncation ≤ 1 count; smaller ones and DontCare regions
# are ignored. The same runs from the command line:
# `python -m thesislib track run --data PATH --from-gt 0.1 0.05 0.2 --out runs/track` and
# `python -m thesislib track eval --data PATH --results runs/track`.

# %%
kitti_root = Path(DATA or (os.environ.get("THESISLIB_KITTI_TRACKING_ROOT") if FULL else None)
                  or sample_path("kitti_tracking"))
kitti_gts, kitti_ignored, kitti_boxes = [], [], []
for label_file in sorted((kitti_root / "training" / "label_02").glob("*.txt")):
    objects = read_tracking_labels(label_file)
    gt, skip = task.kitti_to_mot(objects, min_height=25)
    every, _ = task.kitti_to_mot(objects, min_height=0)  # what a detector could see
    n_frames = int(max(gt[:, 0].max(), every[:, 0].max()))
    kitti_gts.append(gt), kitti_ignored.append(skip)
    kitti_boxes.append([np.c_[every[every[:, 0] == t, 2:4], every[every[:, 0] == t, 2:4] + every[every[:, 0] == t, 4:6]]
                        for t in range(1, n_frames + 1)])
print(f"{len(kitti_gts)} KITTI sequences, {sum(len(b) for b in kitti_boxes)} frames, "
      f"{sum(len(g) for g in kitti_gts)} evaluated boxes of {sum(len(np.unique(g[:, 1])) for g in kitti_gts)} vehicles")
kitti_rows = {}
for level, noise in [("low noise", dict(drop=0.05, jitter=0.02, false_alarms=0.1)),
                     ("high noise", dict(drop=0.2, jitter=0.08, false_alarms=0.5))]:
    dets = [task.noisy_detections(b, (375, 1242), seed=SEED + k, **noise) for k, b in enumerate(kitti_boxes)]
    hyp = [task.make_multitracker(task.ReplayDetector(d)).run([None] * len(d)) for d in dets]
    r = task.evaluate_tracking(kitti_gts, hyp, kitti_ignored)
    kitti_rows[level] = r
    print(f"KITTI, {level:<10}: MOTA {r['MOTA']:.3f}, MOTP {r['MOTP']:.3f}, FP {r['FP']}, FN {r['FN']}, "
          f"IDSW {r['IDSW']}, FM {r['FM']}, IDF1 {r['IDF1']:.3f}")

# %% [markdown]
# ## Tracks on frames (Figs. 5.2–5.4)
#
# Figs. 5.2–5.4 compare the two detectors with the modified SiamRPN on three scenes. The same
# comparison on a held-out drive: each track's id and colour persist over frames.

# %% tags=["nbval-ignore-output"]
names = [f"{d} + SiamRPN + Hungarian" for d in DETECTORS]
strip, titles = [], []
for name in names:
    table = hyps[name][0]
    for t in shown:
        strip.append(viz_tracking.draw_tracks(drive[t].image, table[table[:, 0] == t + 1]))
        titles.append(f"{name.split(' + ')[0]}, frame {t + 1}")
_ = viz.show_strip(strip, titles)

# %% [markdown]
# The whole drive as a GIF, tracked by the proposed system (written to the notebook's
# working folder; `viz_tracking.write_gif`):

# %% tags=["nbval-ignore-output"]
# Every second frame at the frames' own size: the stored page stays small.
gif = viz_tracking.write_gif(workdir / "tracks.gif", viz_tracking.frames_with_tracks(
    [f.image for f in drive], hyps[names[0]][0])[::2], fps=5, scale=1)
Image(filename=str(gif))

# %% [markdown]
# ## Speed
#
# The thesis reports the detector's FPS on a K80 (Table 4.7). Here, the whole loop on this
# CPU, per frame of a held-out drive: detection, one SiamRPN step per track, association.
# The figure depends on the machine and its load; it is printed but not compared.

# %%
tracker = task.make_multitracker(task.ModelDetector(detectors[DETECTORS[0]], SIZE, conf_threshold=conf[DETECTORS[0]]), siamrpn)
start = time.perf_counter()
with torch.inference_mode():
    tracker.run([f.image for f in drive])
print(f"detector + SiamRPN + Hungarian, per frame: {1000 * (time.perf_counter() - start) / len(drive):.0f} ms wall")

# %% [markdown]
# ## Results beside the thesis
#
# | | thesis (Table 4.8, Auckland recordings, GPU) | ours (this notebook, SynthRoad, CPU) |
# |---|---|---|
# | detector | YOLOv5(-CBAM)-Transformer, 150 epochs on 2,250 frames | the same architectures at width 0.125, `DET_STEPS` steps on SynthRoad frames (the file: its own `steps`, printed above) |
# | tracker | SiamRPN (AlexNet) trained on tracking videos | SiamRPN at an eighth of its width with 111/175 crops, `SIAM_STEPS` steps on pairs from three drives (the file: its `siam_steps`) |
# | test data | the thesis' recordings (tens of thousands of boxes) | two held-out 40-frame drives at 128 × 416 (the file: ten); KITTI labels with synthetic detections |
#
# The printed tables put the numbers side by side. They are not comparable in level: our
# drives are short, clean and rendered, and only vehicles of KITTI's moderate size are
# evaluated, while the thesis tracks every vehicle in real traffic. What limits our MOTA is
# the detector: a page of a few minutes on two cores allows `DET_STEPS` training steps per
# detector (its held-out mAP@0.5 is printed above; the thesis' reach 98.9 % and 99.5 %,
# Table 4.7),
# and at the threshold chosen on the training drives its misses dominate the errors of the
# detector rows (the FN column). The page asserts a MOTA floor for the noisy ground-truth
# detections and a lower one for the chapter's detector; the results file asserts the thesis'
# system trained longer. The numbers on this page come out of training and so differ a
# little from machine to machine (other CPU kernels, other thread counts); the floors hold on
# every machine measured (`results/notebook_variants.json`), the digits do not. What SiamRPN
# adds is read off the rows with and without it, and its quality as a single-object tracker
# off the precision and success plots beside the first-box baseline: in the multi-vehicle
# loop it reports a track between detections only when its box is confident and agrees with
# the track's motion, and a SiamRPN trained for only `SIAM_STEPS` steps is weak at that;
# the file's longer-trained one is the fairer measure.
# The DaSiamRPN rows (distractor-aware training and a distractor-aware score) are
# not re-implemented. With `FULL = True` and a GPU the notebook trains the paper-sized
# networks with the thesis' settings.
#
# ## Summary
#
# * The Hungarian algorithm's six steps (§3.1.3) are `tracking.hungarian`; it reaches
#   scipy's optimal total on every matrix tried and is fast enough for a tracker's sizes.
# * `metrics.clear_mot` reproduces py-motmetrics' published TUD values exactly (MOTA, FP, FN,
#   IDSW, FM, MT, ML) and reports MOTP as overlap, as the MOTChallenge devkit and Table 4.8 do.
# * SiamRPN (Eq. 3.29–3.32) trains on pairs cut from SynthRoad drives; its response map,
#   precision plot (Fig. 4.12) and success plot (Fig. 4.13) are drawn above.
# * The multi-vehicle tracker (detector + SiamRPN + Hungarian) runs on held-out drives and on
#   real KITTI trajectories; `python -m thesislib track run|eval` runs it on KITTI tracking or
#   MOTChallenge folders and writes MOTChallenge results.
