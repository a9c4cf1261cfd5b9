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
# # Vehicle distance from one camera: YOLOv7 with a distance in its prediction vector
#
# The thesis ranges vehicles with a single camera (§3.1.4): YOLOv7 detects them, and one more
# element in each anchor's prediction vector estimates each one's distance (Fig. 3.10),
# trained by a squared-error term with weight $\omega = 100$ (Eq. 3.35). CBAM attention and a
# Swin-Transformer encoder in place of the last backbone ELAN and some neck ELANs give
# **YOLOv7-CBAM-Transformer**, which reaches a distance RMSE of 3.701 m on 1,200 KITTI frames
# against YOLOv7's 4.157 m (Table 4.9), with per-range RMSEs in Tables 4.10 and 5.6 and
# per-vehicle estimates in four scenes in Tables 5.7–5.10.
#
# After this notebook you can
#
# * draw YOLOv7's building blocks (ELAN, MP, RepConv), fuse a model for inference and check
#   that its outputs do not change, and count YOLOv7, -tiny and -X as in Table 5.4;
# * extend the prediction vector with a distance and follow Eq. 3.35 through the loss;
# * train a small YOLOv7 with distances on SynthRoad frames read back through the KITTI
#   reader, score it by RMSE per distance range and per scene, and compare it with the
#   classical pinhole-geometry estimate that a learnt model must beat;
# * read the Tables 4.9/4.10/5.6 analogue, with spreads over seeds, from the ablation script.

# %% tags=["parameters"]
# Parameters: the defaults train a CPU-sized YOLOv7-tiny on SynthRoad in a couple of minutes.
# FULL selects the thesis' settings (SGD lr 0.01, batch 1, 5000 iterations, 640 x 640,
# YOLOv7-CBAM-Transformer) on the KITTI object dataset at $THESISLIB_KITTI_ROOT (or DATA).
FULL = False
SEED = 0
DATA = None  # a KITTI-object folder; None: SynthRoad (or $THESISLIB_KITTI_ROOT when FULL)
SIZE = (640, 640) if FULL else (128, 416)  # (H, W), multiples of 32
MODEL = "yolov7-cbam-tr" if FULL else "yolov7-tiny"
WIDTH = None if FULL else 0.125  # a CPU-sized channel multiple
N_TRAIN, N_VAL = (2800, 1200) if FULL else (192, 48)  # the thesis: a 7:3 split of 4,000 frames
STEPS = 5000 if FULL else 600
BATCH = 1 if FULL else 8
OPTIMIZER, LR = ("sgd", 0.01) if FULL else ("adam", 3e-3)  # the thesis' rate; Adam for the short CPU run
# The thesis names no schedule; the CPU run warms up and decays as the detection chapter does.
SCHEDULE, WARMUP = ("constant", 0) if FULL else ("cosine", 60)
GAIN = 100.0  # omega of Eq. 3.35, as the thesis
MAX_DISTANCE = 100.0  # metres, the range of the distance output
CONF = 0.25 if FULL else 0.1  # detections scored by the thesis' protocol; lower for the short CPU run
ABLATION_FILE = "../results/distance_ablation.json"

# %%
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from thesislib import models, utils, viz, viz_distance
from thesislib.data import SynthRoad, sample_path
from thesislib.data.detection import DetectionDataset, collate_detection
from thesislib.losses.yolo import YOLOLoss, YOLOLossConfig
from thesislib.tasks import distance as task
from thesislib.tasks import distance_ablation as ablation

utils.seed_everything(SEED)
utils.set_deterministic(True, threads=utils.default_threads())
overrides = {} if WIDTH is None else {"width": WIDTH}

# %% [markdown]
# ## YOLOv7's building blocks (§3.1.4)
#
# YOLOv7 {cite}`wang2023yolov7` is built from three blocks, drawn below:
#
# * **ELAN**, the efficient layer aggregation network: two 1x1 branches, one feeding a chain
#   of 3x3 convolutions, with every second output of the chain concatenated and mixed by a
#   1x1. Every layer has a short path to the output, the "gradient propagation route" design
#   the thesis credits YOLOv7 with.
# * **MP**, the downsampling transition: a max-pool branch beside a strided-convolution
#   branch, concatenated.
# * **RepConv**, a re-parameterisable convolution {cite}`ding2021repvgg`: while training, a 3x3 and a 1x1
#   convolution and an identity, each with its BatchNorm, are summed; for inference the sum
#   of three linear maps is folded into one 3x3 convolution, which is cheaper and computes
#   the same function.

# %%
_ = viz_distance.draw_yolov7_blocks()

# %% [markdown]
# `fuse()` folds every BatchNorm, every RepConv and YOLOR's implicit layers of the head into
# plain convolutions. On random input in eval mode the outputs stay the same up to float
# rounding:

# %%
check = models.create("yolov7", num_classes=1, distance=True, width=0.25).eval()
x = torch.randn(2, 3, 128, 160)
with torch.no_grad():
    before = torch.cat([o.flatten() for o in check(x)])
    after = torch.cat([o.flatten() for o in check.fuse()(x)])
rel = float((after - before).abs().max() / before.abs().max())
print(f"yolov7 (width 0.25): {sum(isinstance(m, models.common.RepConv) for m in check.modules())} RepConvs fused; "
      f"largest output change relative to the largest output below 1e-4: {rel < 1e-4}")
assert rel < 1e-4

# %% [markdown]
# ### Table 5.4: YOLOv7, -X and -tiny
#
# The thesis' parameter and FLOP counts are the deploy forms at 640 x 640 with 80 classes.
# Ours are counted by the code (FLOPs = 2 x multiply-accumulates, `utils.count_flops`), for
# the training form and after `fuse()`; the precision, recall and mAP columns are the
# thesis' KITTI results, which a CPU cannot reproduce.

# %%
THESIS_5_4 = {"yolov7": (36.9, 104.7, 94.8, 92.1, 96.9, 73.0), "yolov7x": (71.3, 189.9, 93.5, 91.3, 95.1, 70.5),
              "yolov7-tiny": (6.2, 13.8, 84.3, 80.5, 87.3, 60.8)}
print(f"{'model':<12}{'params (train)':>16}{'params (fused)':>16}{'GFLOPs':>8}   thesis: params, GFLOPs, P, R, "
      "mAP@0.5, mAP@0.5:0.95")
for name, thesis in THESIS_5_4.items():
    net = models.create(name, num_classes=80).eval()
    train_form = utils.count_parameters(net)
    net.fuse()
    flops = utils.count_flops(net.to("meta"), torch.zeros(1, 3, 640, 640, device="meta"))
    print(f"{name:<12}{train_form:>16,}{utils.count_parameters(net):>16,}{flops / 1e9:>8.1f}   "
          f"{thesis[0]} M, {thesis[1]} G, {thesis[2]} %, {thesis[3]} %, {thesis[4]} %, {thesis[5]} %")

# %% [markdown]
# ## The extended prediction vector (Fig. 3.10)
#
# Each anchor of each cell predicts $t_x, t_y, t_w, t_h$, an objectness and one score per
# class. The thesis appends a distance $d$. Here it is one logit $t_d$ per anchor
# (class-agnostic) or one per class (class-aware, the form Eq. 3.35 sums over), decoded as
#
# $$d = d_{\max}\,\sigma(t_d),\qquad d_{\max} = 100\ \text{m},$$
#
# a bounded output whose gradient is finite for any logit; at initialisation every anchor
# says $d_{\max}/2$. The per-anchor vector grows by 1, or by the number of classes:

# %%
x = torch.zeros(1, 3, *SIZE)
for kwargs in ({}, {"distance": True}, {"num_classes": 3, "distance": True, "distance_per_class": True}):
    net = models.create(MODEL, **{"num_classes": 1, **kwargs, **overrides})
    shapes = [tuple(o.shape) for o in net(x)]
    print(f"{str(kwargs):<62} {shapes[0]} ... {net.detect.num_outputs} values per anchor")

# %% [markdown]
# ## The data: SynthRoad frames through the KITTI reader
#
# The thesis randomly draws 4,000 KITTI frames and splits them 7:3. We render SynthRoad
# frames, write them as a KITTI object dataset and read them back with the KITTI reader; the
# distance of each vehicle is the forward distance $z$ of KITTI's `location` (the centre of
# the 3-D box's bottom face), which is what SynthRoad's frames carry too. The thesis does not
# say whether it ranges by $z$ or by the Euclidean distance; `distance="euclidean"` gives the
# latter. A box whose label has no usable distance (KITTI's -1000 placeholder, negative or zero
# $z$, beyond 100 m) stays a detection target without a distance. As in the detection chapter,
# vehicles count at KITTI's "moderate" difficulty.

# %%
workdir = Path(tempfile.mkdtemp(prefix="thesislib_distance_"))
moderate = dict(min_height=0.067 * SIZE[0], max_occlusion=1, max_truncation=0.3, distance="z",
                max_distance=MAX_DISTANCE)
data_root = DATA or (os.environ.get("THESISLIB_KITTI_ROOT") if FULL else None)
if data_root is None:
    synth = SynthRoad(seed=SEED, size=SIZE)
    synth.export_kitti(workdir / "train", N_TRAIN)
    synth.export_kitti(workdir / "val", N_VAL, start=10**6)  # scenes never trained on
    train_set = DetectionDataset(workdir / "train", SIZE, flip=True, **moderate)
    fit_set = DetectionDataset(workdir / "train", SIZE, **moderate)
    val_set = DetectionDataset(workdir / "val", SIZE, **moderate)
else:  # a real dataset: a 7:3 split in file order
    full = DetectionDataset(data_root, SIZE, **moderate)
    cut = len(full) * 7 // 10
    train_set = torch.utils.data.Subset(DetectionDataset(data_root, SIZE, flip=True, **moderate), range(cut))
    fit_set, val_set = torch.utils.data.Subset(full, range(cut)), torch.utils.data.Subset(full, range(cut, len(full)))
dist = {name: torch.cat([s[i]["distances"] for i in range(len(s))]).numpy() for name, s in
        (("training", fit_set), ("held-out", val_set))}
print(f"{len(train_set)} training and {len(val_set)} held-out frames of {SIZE[0]} x {SIZE[1]}; "
      f"{len(dist['held-out'])} held-out vehicles, {np.isnan(dist['held-out']).sum()} without a distance")
_ = viz.distance_histogram({k: v[np.isfinite(v)] for k, v in dist.items()})

# %% [markdown]
# ## The classical reference: pinhole geometry
#
# Before learning anything, a camera with focal length $f_y$ (pixels) ranges a vehicle of
# known height $H$ from its box height $h$: $d = f_y H / h$ (§2.10, monocular ranging from a
# known size). One class "vehicle" has no single height, so $H$ is fitted on the training
# frames (the median of $d\,h / f_y$); vans and trucks then come out too near, cars a little
# too far. A second classical estimate uses the road: the bottom edge $y_2$ of a box that
# stands on a flat road seen from $h_{cam} = 1.65$ m gives $d = f_y h_{cam} / (y_2 - c_y)$.
# SynthRoad's road is exactly flat and its camera exactly level, so this one is strong here;
# it ranges the nearest corner rather than the box centre, and it breaks on real roads
# with slopes and pitching cameras. Both take the detector's own boxes, so they are scored on
# exactly the same vehicles as the learnt distances.

# %%
height_prior = task.fit_height_prior(fit_set)
print(f"fitted height prior H = {height_prior:.2f} m (KITTI's mean car is 1.53 m tall, a van 2.10 m, a truck 3.10 m)")

# %% [markdown]
# ## The distance loss (Eq. 3.35)
#
# At every positive anchor (the anchors and cells the YOLO loss assigns to a vehicle), the
# distance term is $\omega \sum_k C_{ijk} (d'_{ijk} - d_{ij})^2$ with $\omega = 100$, where
# $C_{ijk}$ is the predicted probability of class $k$ (class-aware form; 1 for one class).
# We take the squared error on $d / d_{\max}$ rather than on metres: with $\omega = 100$, a
# 10 m error on squared metres would add $10^4$ to a loss whose other terms are of order 0.1,
# while on the normalised scale it adds 1, and a 3 m error 0.09. Even so, the distance term
# dominates at the start, when every anchor says 50 m:

# %%
net = models.create(MODEL, num_classes=1, distance=True, **overrides)
batch = collate_detection([train_set[i] for i in range(BATCH)])
loss_cfg = YOLOLossConfig(distance=GAIN)
_, terms = YOLOLoss.for_model(net, loss_cfg)(net(batch["image"]), batch["targets"])
print(f"targets {tuple(batch['targets'].shape)}: image, class, x1, y1, x2, y2, distance (m)")
print("loss terms at initialisation:", {k: round(v, 3) for k, v in terms.items()})
print(f"distance term / box term at initialisation: {terms['distance'] / terms['box']:.0f}")

# %% [markdown]
# ## Training
#
# The thesis trains with learning rate 0.01, batch 1, for 5000 iterations (§4.1.4); YOLOv7's
# own settings (SGD, momentum 0.937, batch 16, 300 epochs) are `task.V7_TRAIN`. On two CPU
# cores we train YOLOv7-tiny at width 0.125 (about 0.1 M parameters) for only a short run of
# batch 8 with Adam at a larger rate, warmed up over 60 steps and decayed along a cosine to 5 %
# (the detection chapter's recipe), which learns far faster than the thesis' constant rate in
# a budget this short. `FULL = True` restores the thesis' settings.

# %% tags=["nbval-ignore-output"]
config = dataclasses.replace(task.THESIS_TRAIN, max_steps=STEPS, batch_size=BATCH, optimizer=OPTIMIZER, lr=LR,
                             lr_schedule=SCHEDULE, warmup_steps=WARMUP, final_lr_ratio=0.05,
                             betas=(0.937, 0.999), seed=SEED, log_every=max(STEPS // 20, 1),
                             device="cuda" if FULL and torch.cuda.is_available() else "cpu")
start = time.perf_counter()
run = task.train_distance(MODEL, train_set, config, loss_cfg, max_distance=MAX_DISTANCE, **overrides)
print(f"{MODEL}: {utils.count_parameters(run.model):,} parameters")
print(f"{MODEL}: trained in {time.perf_counter() - start:.0f} s wall")
last = run.history[-1]
print("loss terms at the end:", {k: round(last[k], 3) for k in ("box", "obj", "distance")})
if not FULL:  # the margin: results/notebook_variants.json
    utils.assert_bound("distance loss term, last logged", last["distance"], upper=1.3)
_ = viz_distance.plot_loss_terms(run.history)

# %% [markdown]
# ## Evaluation: RMSE per distance range (Tables 4.9, 4.10)
#
# Two protocols (`tasks.distance`). **Ranging at the true boxes** isolates the distance
# output: for every held-out vehicle, the learnt distance read at the anchors the loss trains
# for its true box (their mean), and the two pinhole estimates from the same true box. The **thesis'
# protocol** scores detections: those above a confidence threshold are matched to the vehicle
# they overlap most (IoU >= 0.5; greedy in score order, one vehicle per detection, COCO's rule)
# and the RMSE (Eq. 3.41) is over the matched pairs; misses and false detections are counted
# beside it. Both bin by the **true** distance: 0–10 m, 10–20 m, beyond 20 m.

# %% tags=["nbval-ignore-output"]
result = task.evaluate_distance(run.model, val_set, conf_threshold=CONF, height_prior=height_prior)


def report_row(label: str, r: dict) -> str:
    bins = "".join(f"{b['rmse']:>9.3f}" for b in r["per_bin"])
    return f"{label:<26}{r['rmse']:>8.3f}{bins}{r['mae']:>8.3f}{r['rel']:>8.3f}{r['count']:>7}"


header = f"{'RMSE (m)':>8}{'0-10m':>9}{'10-20m':>9}{'>20m':>9}{'MAE':>8}{'rel':>8}{'pairs':>7}"
print(f"{'at the true boxes':<26}{header}")
for key, label in (("learnt", f"{MODEL} (learnt)"), ("pinhole_height", "pinhole, box height"),
                   ("pinhole_ground", "pinhole, ground contact")):
    print(report_row(label, result.ranging[key]))
print(f"\n{f'detections > {CONF}':<26}{header}")
print(report_row(f"{MODEL} (learnt)", result.model))
print(report_row("pinhole, box height", result.baselines["height"]))
print(report_row("pinhole, ground contact", result.baselines["ground"]))
print(f"vehicles {result.model['num_gt']}, matched {result.model['matched']}, missed {result.model['missed']}, "
      f"false detections {result.model['false']}; mAP@0.5 {result.detection['map50']:.3f}")
assert result.ranging["learnt"]["rmse"] < result.ranging["pinhole_height"]["rmse"], \
    "the learnt distances must beat the pinhole baseline"
# A ceiling whose margin comes from the spread over CPU kernels and thread counts
# (results/notebook_variants.json): the mean relative error, which far outliers sway less than the RMSE.
if not FULL:
    utils.assert_bound("learnt ranging relative error at the true boxes", result.ranging["learnt"]["rel"], upper=0.195)

# %% [markdown]
# At the true boxes the learnt distance beats the box-height estimate, whose single height
# prior cannot tell a car from a truck (its error explodes beyond 20 m, where the far
# vehicles include vans and trucks), but not the ground-contact estimate, which is nearly
# exact on SynthRoad's flat road and level camera at a known height; a real road and a
# pitching car break that assumption (see the KITTI frames below). In a run this short the
# detector itself is weak: it finds few vehicles, mostly near and unoccluded ones, so the
# thesis' protocol scores a few dozen pairs at most, and which estimate wins on them changes
# from seed to seed. At this budget that protocol says more about the detector than about
# the ranging; the ranging at the true boxes is the comparison this page asserts.

# %% tags=["nbval-ignore-output"]
_ = viz_distance.plot_error_vs_distance({"learnt": result.ranging["learnt"]["pairs"],
                                         "pinhole, box height": result.ranging["pinhole_height"]["pairs"],
                                         "pinhole, ground contact": result.ranging["pinhole_ground"]["pairs"]})

# %% [markdown]
# ## Per-vehicle estimates in single scenes (Tables 5.7–5.10)
#
# The thesis lists, for four scenes, every vehicle's true distance beside each model's
# estimate and marks misses ("Nan") and false detections. The same for the three held-out
# frames with the most vehicles, in metres: the learnt and box-height estimates at the true
# box, and the distance of the matched detection ("-": missed; a row without a true distance
# is a false detection).

# %% tags=["nbval-ignore-output"]
counts = [len(t["boxes"]) for t in result.targets]
scenes = sorted(np.argsort(counts, kind="stable")[::-1][:3].tolist())
cell = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
for i in scenes:
    item, target = val_set[i], result.targets[i]
    learnt = task.distances_at_boxes(run.model, item["image"][None], [item["boxes"]])[0]
    at_boxes = {"learnt": learnt, "pinhole": task.pinhole_distance(item["boxes"], item["camera"], "height",
                                                                   height_prior)}
    rows = task.per_object_rows(result.predictions[i], target, keys=("distances",), at_boxes=at_boxes)
    print(f"scene {target['name']}:  {'true':>6}{'learnt':>9}{'pinhole':>9}{'detected':>10}")
    for k, r in enumerate(rows, 1):
        print(f"  object {k:<3}{cell(r['true']):>8}{cell(r['learnt']):>9}{cell(r['pinhole']):>9}{cell(r['distances']):>10}")

# %% tags=["nbval-ignore-output"]
images = [(val_set[i]["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8) for i in scenes]
_ = viz_distance.show_distance_detections(images, [result.predictions[i] for i in scenes],
                                          [result.targets[i] for i in scenes],
                                          [f"held-out frame {result.targets[i]['name']}: true (green), detected (orange)"
                                           for i in scenes])

# %% [markdown]
# ### Real KITTI frames
#
# The same model on the real KITTI object frames that ship with the library, with their true
# distances from the labels (Car, Van, Truck; DontCare dropped). It was trained on SynthRoad
# only, so its detections and distances on real images are poor; this is the honest carry-over
# of a few CPU minutes of synthetic training, not a KITTI result.

# %% tags=["nbval-ignore-output"]
real = DetectionDataset(sample_path("kitti_object"), SIZE, distance="z", max_distance=MAX_DISTANCE)
real_result = task.evaluate_distance(run.model, real, conf_threshold=CONF, height_prior=height_prior)

def metres(value, missing: str) -> str:
    return missing if value is None else f"{value:.1f} m"


for i, target in enumerate(real_result.targets):
    rows = task.per_object_rows(real_result.predictions[i], target)
    print(f"KITTI {target['name']}: " + ", ".join(f"{metres(r['true'], 'false')} -> {metres(r['distances'], 'missed')}"
                                                  for r in rows))
print(f"matched {real_result.model['matched']} of {real_result.model['num_gt']} real vehicles, "
      f"{real_result.model['false']} false detections")
print(f"{'at the true boxes':<26}{header}")
for key in ("learnt", "pinhole_height", "pinhole_ground"):
    print(report_row(key, real_result.ranging[key]))

# %% [markdown]
# ## Tables 4.9, 4.10 and 5.6: the variants at an equal budget
#
# Training YOLOv7, -CBAM and -CBAM-Transformer for several seeds does not fit in this
# notebook, so a script does it and writes `results/distance_ablation.json` with the exact
# command, seeds, versions and machine:
#
# ```
# python -m thesislib distance ablation --out results/distance_ablation.json
# ```
#
# First, a two-step run of the same script proves it still works (its numbers mean nothing):

# %%
smoke = ablation.run_ablation(dataclasses.replace(ablation.AblationConfig(), variants=("-cbam-tr",), seeds=(0,),
                                                  steps=2, batch_size=2, train_frames=4, val_frames=2))
print([(r["name"], r["params"]) for r in smoke["runs"]])

# %%
if not Path(ABLATION_FILE).exists():
    print(f"{ABLATION_FILE} has not been generated yet: run the command above, then re-execute this page.")
report = json.loads(Path(ABLATION_FILE).read_text()) if Path(ABLATION_FILE).exists() else smoke
cfg = report["config"]
print("command:", report["command"])
print(f"budget: {cfg['steps']} steps of batch {cfg['batch_size']}, {cfg['optimizer']} lr {cfg['lr']}, "
      f"{cfg['base']} variants at width {cfg['width']}, {cfg['train_frames']} training / {cfg['val_frames']} "
      f"held-out frames of {cfg['image_size'][0]} x {cfg['image_size'][1]}, seeds {cfg['seeds']}")
if report is not smoke:
    print("machine:", report["environment"]["platform"], "| torch", report["environment"]["torch"])

# %%
print("ours: RMSE (m) at the true boxes, mean ± std over seeds; pinhole: box height on the same boxes")
print(f"{'method':<26}{'thesis RMSE':>12}{'0-10m':>7}{'10-20m':>7}{'>20m':>7}   {'ours RMSE':>13}"
      f"{'0-10m':>8}{'10-20m':>8}{'>20m':>8}{'pinhole':>8}{'mAP50':>7}")
for r in ablation.summary_rows(report):
    thesis = ablation.THESIS_TABLE_5_6.get(r["thesis_name"], (float("nan"),) * 4)
    ours = "".join(f"{v:>8.2f}" for v in r["rmse_bins"])
    print(f"{r['thesis_name']:<26}{ablation.THESIS_TABLE_4_9.get(r['thesis_name'], float('nan')):>12.3f}"
          f"{thesis[0]:>7.2f}{thesis[1]:>7.2f}{thesis[2]:>7.2f}   {r['rmse']:>6.2f}±{r['rmse_std']:<6.2f}{ours}"
          f"{r['pinhole']:>8.2f}{r['map50']:>7.3f}")
print("\npaired with the plain model of the same seed (ranging RMSE, m):")
for r in ablation.summary_rows(report)[1:]:
    within = abs(r["delta_rmse"]) <= 2 * r["delta_rmse_std"] if np.isfinite(r["delta_rmse_std"]) else None
    verdict = {True: "within twice its spread over seeds", False: "larger than twice its spread", None: "one seed"}[within]
    print(f"  {r['thesis_name']:<26} {r['delta_rmse']:+.2f} ± {r['delta_rmse_std']:.2f}  ({verdict})")

# %% [markdown]
# The thesis finds CBAM 0.07 m and CBAM-Transformer 0.46 m better than plain YOLOv7 (Table
# 4.9), after 5000 iterations on KITTI. The verdicts above say whether our differences exceed
# the spread over seeds; at a budget of minutes on synthetic frames an ordering within that
# spread is not evidence either way.
#
# ### What $\omega = 100$ does to the other terms
#
# The loss terms at initialisation above show the distance term hundreds of times larger than
# the box and objectness terms (the ratio is printed there), and it is still the largest term
# at the end of training (printed with the training). The same
# script, run for plain YOLOv7-tiny with $\omega = 1$ and the same seeds, writes a second file:
#
# ```
# python -m thesislib distance ablation --variants plain --gain 1 --seeds 0 1 2 --out results/distance_ablation_gain1.json
# ```

# %%
GAIN_FILES = {100.0: ABLATION_FILE, 1.0: "../results/distance_ablation_gain1.json"}
print(f"{'omega':>6}{'ranging RMSE (m)':>20}{'mAP@0.5':>16}{'matched':>9}")
for gain, path in GAIN_FILES.items():
    if not Path(path).exists():
        print(f"{gain:>6.0f}  {path} has not been generated yet")
        continue
    gain_report = json.loads(Path(path).read_text())
    assert gain_report["config"]["distance_gain"] == gain, path
    plain = next(r for r in ablation.summary_rows(gain_report) if r["variant"] == "")
    print(f"{gain:>6.0f}{plain['rmse']:>12.2f} ± {plain['rmse_std']:<5.2f}{plain['map50']:>9.3f} ± {plain['map50_std']:<5.3f}"
          f"{plain['count']:>7.1f}")

# %% [markdown]
# Read the two rows together: at this budget the large gain buys no better ranging at the true
# boxes, and the detector it shares its features with learns far less, so fewer vehicles are
# matched and the thesis' protocol has less to score. The thesis trains 5000 iterations on
# real data, where the detection terms have time to catch up; we keep its $\omega$ as the
# default and the chapter's setting, and the argument (`--gain`, `YOLOLossConfig.distance`)
# is there for the trade-off.

# %% [markdown]
# ## Results beside the thesis
#
# | | thesis (Tables 4.9, 4.10, 5.6; KITTI, GPU) | ours (this page, SynthRoad, 2 CPU cores) |
# |---|---|---|
# | data | 2,800 training / 1,200 test KITTI frames | SynthRoad frames at 128 × 416 (above) |
# | budget | 5000 iterations, batch 1, lr 0.01 | a short Adam run of batch 8 (above) |
# | model | YOLOv7-CBAM-Transformer (about 37 M parameters) | YOLOv7-tiny at width 0.125 (about 0.1 M) |
# | distance RMSE | 3.701 m (YOLOv7: 4.157 m), on matched detections | printed above: at the true boxes and on matched detections, with the pinhole baselines on the same vehicles |
#
# Our numbers are not the thesis' and should not be read as such: the data are synthetic
# (flat roads, a level camera at a known height, three vehicle shapes), the images a third of
# KITTI's resolution, the model a few hundred times smaller and trained for minutes. What
# carries over is the method and the comparisons: the learnt distance against the classical
# estimates on the same detections, the error growing with the distance, and the per-scene
# tables in which a single miss or false alarm weighs more than the ranging error itself,
# as the thesis finds in Tables 5.7–5.10. The ablation rows come from
# `results/distance_ablation.json` when it exists; if the page says it has not been
# generated, the row shown is the smoke run and means nothing.
#
# ## Summary
#
# * YOLOv7, -tiny and -X are rebuilt with RepConv and implicit layers; `fuse()` gives the
#   deploy form with unchanged outputs; the parameter counts above match Table 5.4, and our
#   GFLOPs differ from its in the first decimal (both printed above).
# * The prediction vector carries one distance per anchor (or per class), decoded as
#   $d_{\max}\sigma(t_d)$ and trained by Eq. 3.35 on the normalised distance with $\omega = 100$.
# * `metrics.distance_rmse` and `metrics.distance_report` give the thesis' RMSE per range
#   and the misses and false detections beside it.
# * On held-out SynthRoad frames the learnt distances beat the box-height pinhole estimate on
#   the same true boxes (asserted above); the ground-contact estimate, exact on a flat road,
#   stays better at this budget. On the few vehicles the short-run detector finds, the
#   comparison is too small to rank the three.
# * $\omega = 100$ makes the distance term dominate the loss; at this budget it costs the
#   detector most of its mAP without better ranging (the two-gain table above).
