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
# # Vehicle detection: YOLOv5 with CBAM, SE, CA and a Swin-Transformer head
#
# The tracking system of the thesis (§3.1.3) first detects every vehicle in a frame with
# **YOLOv5-CBAM-Transformer**: YOLOv5 (release v5.0) with a CBAM attention block after each
# concatenation of the neck and a Swin-Transformer encoder in the head. Table 4.7 compares it
# with YOLOv5 and its SE and Coordinate-Attention variants, each with and without the
# Transformer, on 3,000 labelled Auckland dash-cam frames, and reports mAP@0.5 = 99.5 % and
# mAP@0.5:0.95 = 88.7 % at 37 FPS for the proposed model.
#
# After this notebook you can
#
# * build each of the thesis' detectors by name and see where every module sits, with its
#   parameters and GFLOPs (the yolov5s of v5.0 has exactly 7,276,605 parameters);
# * follow a prediction from raw logits to a box (Eq. 3.8–3.11) and a ground-truth box to
#   the anchors and cells that learn it (the shape rule, three cells per box);
# * train a detector on SynthRoad frames read back through the KITTI reader, measure it with
#   COCO-style mAP@0.5 and mAP@0.5:0.95 (checked against pycocotools) and its FPS;
# * read the Table 4.7 analogue, with spreads over seeds, from the ablation script's results.
#
# The tracking half of the chapter (SiamRPN and Hungarian association) uses this detector.

# %% tags=["parameters"]
# Parameters: the defaults train tiny detectors on SynthRoad in a few CPU minutes. FULL selects
# the thesis' settings (Adam, lr 1e-4, batch 16, 150 epochs, 640 x 640, yolov5s) on the KITTI
# object dataset at $THESISLIB_KITTI_ROOT (or DATA); run it on a GPU.
FULL = False
SEED = 0
DATA = None  # KITTI-object or YOLO-format folder; None: SynthRoad (or $THESISLIB_KITTI_ROOT when FULL)
SIZE = (640, 640) if FULL else (128, 416)  # (H, W), multiples of 32
MODELS = ("yolov5s", "yolov5s-cbam-tr") if FULL else ("yolov5n-cbam-tr",)  # the proposed detector
WIDTH = None if FULL else 0.125  # a CPU-sized width multiple (yolov5n: 0.25)
N_TRAIN, N_VAL = (2250, 750) if FULL else (256, 64)  # the thesis: a 3:1 split of 3,000 frames
STEPS = 150 * (N_TRAIN // 16) if FULL else 500
LR = 1e-4 if FULL else 3e-3  # the thesis' Adam rate; a larger one for the short CPU run
SCHEDULE = dict() if FULL else dict(lr_schedule="cosine", warmup_steps=STEPS // 10, final_lr_ratio=0.05)
BATCH = 16 if FULL else 8
ABLATION_FILE = "../results/detection_ablation.json"

# %%
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from thesislib import models, utils, viz, viz_detection
from thesislib.data import SynthRoad, kitti, sample_path
from thesislib.data.detection import DetectionDataset, collate_detection
from thesislib.losses.yolo import build_targets
from thesislib.metrics import images_per_second, mean_average_precision
from thesislib.tasks import detection as task
from thesislib.tasks import detection_ablation as ablation

utils.seed_everything(SEED)
utils.set_deterministic(True, threads=utils.default_threads())
overrides = {} if WIDTH is None else {"width": WIDTH}

# %% [markdown]
# ## Where each module sits (§3.1.3, Fig. 3.8)
#
# YOLOv5 v5.0 is a Focus stem, four CSP stages with C3 blocks and SPP(5, 9, 13) at stride 32
# (the backbone), a PANet neck that goes top-down and then bottom-up with four
# concatenations, and a Detect head with three anchors per level at strides 8, 16 and 32.
# Two factors give every size: `depth` scales the number of bottlenecks, `width` the channels.
# The table lists the top-level layers of `yolov5s` and `yolov5s-cbam-tr` at 640 × 640.

# %%
def layer_table(name: str) -> None:
    model = models.create(name, num_classes=80)
    print(f"{name}: {utils.count_parameters(model):,} parameters, "
          f"{utils.count_flops(model, torch.zeros(1, 3, 640, 640)) / 1e9:.1f} GFLOPs at 640 x 640")
    print(f"  {'layer':<14}{'module':<16}{'params':>10}  output [C, H, W]")
    for row in model.layer_table((640, 640)):
        shape = row["output"] if row["name"] != "detect" else "3 levels"
        print(f"  {row['name']:<14}{row['module']:<16}{row['params']:>10,}  {shape}")


layer_table("yolov5s")

# %%
layer_table("yolov5s-cbam-tr")

# %% [markdown]
# The differences are exactly the thesis' modifications: `cat_attn*` are the four CBAM blocks
# after the neck's concatenations (Eq. 3.33–3.34), and `out5`, the head's last C3, is now a
# `C3STR` whose bottlenecks are a Swin stage of one W-MSA and one SW-MSA block
# (Eq. 3.25–3.28; the library's one window-attention implementation, shared with the depth
# chapter). SE and CA sit after the last backbone layer (`backbone_attn`); `-se-c3` puts SE in
# every bottleneck of the backbone C3s, the thesis' second way of adding it.
#
# `fuse()` folds each BatchNorm into its convolution for inference. Every variant prints its
# own count (80 classes, training form, and fused):

# %%
for name in [n for n in models.available() if n.startswith("yolov5s")]:
    model = models.create(name, num_classes=80)
    train_form = utils.count_parameters(model)
    print(f"{name:<18}{train_form:>12,}{utils.count_parameters(model.fuse()):>12,}")

# %% [markdown]
# ### Light models (Table 5.1)
#
# Table 5.1 compares YOLOv5 with four light third-party YOLOs at their own input sizes. The
# YOLOv5 rows below are counted by the code; the other rows are the thesis' numbers, **not
# re-implemented** here (YOLO-Fastest, ShuffleV2-YOLOv5, YOLOv4-tiny, YOLOv3-tiny).

# %%
print(f"{'network':<22}{'input':>10}{'GFLOPs':>9}{'params (M)':>12}   source")
for name, thesis_row in [("YOLO-fastest", (320, 0.25, 0.35)), ("Shufflev2-YOLOv5", (320, 1.43, 1.62)),
                         ("Shufflev2-YOLOv5", (416, 2.42, 1.62)), ("YOLOv4-tiny", (416, 5.62, 8.86)),
                         ("YOLOv3-tiny", (416, 6.96, 6.06))]:
    size, flops, params = thesis_row
    print(f"{name:<22}{f'{size}x{size}':>10}{flops:>9.2f}{params:>12.2f}   thesis, not re-implemented")
print(f"{'YOLOv5 (thesis)':<22}{'640x640':>10}{17.0:>9.2f}{7.30:>12.2f}   thesis")
for name in ("yolov5n", "yolov5s", "yolov5m"):
    model = models.create(name, num_classes=80)
    for size in (320, 416, 640):
        flops = utils.count_flops(model, torch.zeros(1, 3, size, size)) / 1e9
        print(f"{name:<22}{f'{size}x{size}':>10}{flops:>9.2f}{utils.count_parameters(model) / 1e6:>12.2f}   ours")

# %% [markdown]
# ## The data: SynthRoad frames through the KITTI reader
#
# The thesis' Auckland dataset is not public. We render SynthRoad frames, write them as a
# KITTI object dataset and read them back with `kitti.KittiObjectDataset`, the same reader
# a user points at KITTI itself. Cars, vans and trucks form the single class *vehicle*. As
# in KITTI's "moderate" difficulty, a vehicle counts if it is at least 6.7 % of the image
# height tall (25 of KITTI's 375 rows), at most partly occluded and at most 30 % truncated;
# smaller ones are neither targets nor ground truth. Training and held-out frames are
# different scenes.

# %%
workdir = Path(tempfile.mkdtemp(prefix="thesislib_detect_"))
moderate = dict(min_height=0.067 * SIZE[0], max_occlusion=1, max_truncation=0.3)
data_root = DATA or (os.environ.get("THESISLIB_KITTI_ROOT") if FULL else None)
if data_root is None:
    synth = SynthRoad(seed=SEED, size=SIZE)
    synth.export_kitti(workdir / "train", N_TRAIN)
    synth.export_kitti(workdir / "val", N_VAL, start=10**6)
    train_set = DetectionDataset(workdir / "train", SIZE, flip=True, **moderate)
    val_set = DetectionDataset(workdir / "val", SIZE, **moderate)
else:  # a real dataset: the last quarter of its frames is held out
    full = DetectionDataset(data_root, SIZE, **moderate)
    cut = len(full) * 3 // 4
    train_set = torch.utils.data.Subset(DetectionDataset(data_root, SIZE, flip=True, **moderate), range(cut))
    val_set = torch.utils.data.Subset(full, range(cut, len(full)))
counts = [len(val_set[i]["boxes"]) for i in range(len(val_set))]
print(f"{len(train_set)} training and {len(val_set)} held-out frames of {SIZE[0]} x {SIZE[1]}; "
      f"{np.mean(counts):.2f} vehicles per held-out frame")

# %%
sample = val_set[0]
_ = viz.show_strip([viz.draw_boxes((sample["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                                   sample["boxes"].numpy())], ["a held-out frame and its vehicles"], ncols=1)

# %% [markdown]
# ## From logits to a box (Eq. 3.8–3.11)
#
# Each cell of a level with stride $s$ predicts, per anchor $(p_w, p_h)$, four offsets
# $t_x, t_y, t_w, t_h$, an objectness and the class scores. The box is
#
# $$b_x = 2\sigma(t_x) - 0.5 + c_x,\quad b_y = 2\sigma(t_y) - 0.5 + c_y,\quad
#   b_w = p_w\,(2\sigma(t_w))^2,\quad b_h = p_h\,(2\sigma(t_h))^2,$$
#
# in cells (times $s$ in pixels), where $(c_x, c_y)$ is the cell's top-left corner. So a cell
# can place a centre from half a cell before its corner to half a cell past its far side,
# and a box from 0 to 4 times its anchor, which is why the loss may assign a box to the
# neighbouring cells and to any anchor within a factor 4. At $t = 0$ a cell predicts its
# anchor centred at its middle:

# %%
t = torch.zeros(1, 1, 2, 3, 6)  # one level, one anchor of 20 x 40 px, stride 8, a 2 x 3 grid
boxes = models.yolov5.decode([t], torch.tensor([[[20.0, 40.0]]]), (8,))
print("cell (0, 0) at t = 0:", boxes[0, 0, :4].tolist(), "(cx, cy, w, h in pixels)")
assert boxes[0, 0, :4].tolist() == [4.0, 4.0, 20.0, 40.0]

# %% [markdown]
# ## Which cells learn a box: the shape rule (§3.1.3)
#
# YOLOv5 assigns a ground-truth box to every anchor whose width and height ratios to it are
# below 4 (on every level, no max-IoU matching), and besides the cell holding the centre, to
# the two neighbouring cells nearest to it. The figure shows one vehicle at stride 8: the
# shaded cells, the range each can reach (dashed), and the matched anchors.

# %%
frame = val_set[int(np.argmax(counts))]
tall = int(torch.argmax(frame["boxes"][:, 3] - frame["boxes"][:, 1]))
one = torch.cat([torch.zeros(1, 2), frame["boxes"][tall:tall + 1]], 1)  # [1, 6]: image 0, class 0
detector = models.create(MODELS[0], num_classes=1, **overrides)
grids = [(SIZE[0] // s, SIZE[1] // s) for s in (8, 16, 32)]
levels = build_targets(grids, one, detector.detect.anchors, (8, 16, 32))
image = (frame["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
_ = viz_detection.show_target_assignment(image, one[0, 2:].tolist(), levels[0], 8,
                                         detector.detect.anchors[0].numpy())
print("positives per level for this box:", [len(level.image) for level in levels])

# %% [markdown]
# Over the whole training set, the neighbour cells triple the positives, the thesis' "at
# least three times" (§3.1.3):

# %%
batch = collate_detection([train_set[i] for i in range(len(train_set))])
with_n = sum(len(lv.image) for lv in build_targets(grids, batch["targets"], detector.detect.anchors, (8, 16, 32)))
without = sum(len(lv.image) for lv in build_targets(grids, batch["targets"], detector.detect.anchors, (8, 16, 32),
                                                     neighbours=False))
print(f"{len(batch['targets'])} boxes: {without} positives from the centre cells, {with_n} with the neighbours "
      f"({with_n / without:.2f} x)")

# %% [markdown]
# ## The loss (Eq. 3.12–3.15)
#
# At the positives, the box loss is $1 - \mathrm{CIoU}$ (Eq. 3.14–3.15;
# `YOLOLossConfig(iou_kind="giou")` gives the GIoU of Eq. 3.13), objectness is a BCE
# (Eq. 3.12) against the predicted box's IoU at the positives and 0 elsewhere, weighted
# 4.0, 1.0, 0.4 for P3, P4, P5, and the class BCE is used only with more than one class. The
# gains 0.05, 1.0, 0.5 are scaled with the number of levels, classes and the image size as
# in the reference. The code is `thesislib/losses/yolo.py`.
#
# ## Training
#
# The thesis trains with Adam, learning rate $10^{-4}$, batch 16 for 150 epochs (§4.1.3). On
# two CPU cores we train the proposed YOLOv5-CBAM-Transformer at width 0.125 (half of
# yolov5n) for only `STEPS` steps of batch 8 with a larger rate (warmed up over the first
# tenth of the steps and decayed along a cosine, the shape of YOLOv5's one-cycle schedule),
# which keeps this page within its few minutes on a laptop CPU; `FULL = True` restores the
# thesis' settings and trains yolov5s and yolov5s-cbam-tr.

# %% tags=["nbval-ignore-output"]
config = dataclasses.replace(task.THESIS_TRAIN, max_steps=STEPS, lr=LR, batch_size=BATCH, seed=SEED, **SCHEDULE,
                             eval_every=STEPS // 2, log_every=max(STEPS // 20, 1),
                             device="cuda" if FULL and torch.cuda.is_available() else "cpu")
runs = {}
for name in MODELS:
    start = time.perf_counter()
    runs[name] = task.train_detector(name, train_set, config, val_set=val_set, **overrides)
    print(f"{name}: trained for {STEPS} steps in {time.perf_counter() - start:.0f} s wall")

# %% tags=["nbval-ignore-output"]
_ = viz_detection.plot_training_curves({name: run.history for name, run in runs.items()})

# %% [markdown]
# As in Fig. 4.10, the three losses fall fastest at first; precision, recall and mAP are
# measured on the held-out frames at each evaluation.
#
# ## Evaluation: mAP@0.5, mAP@0.5:0.95, precision, recall
#
# `metrics.mean_average_precision` is COCO's: greedy matching in score order per class,
# 101-point interpolated precision, averaged over IoU thresholds 0.5, 0.55, …, 0.95 for
# mAP@0.5:0.95. It agrees with pycocotools to 1e-3 (`tests/test_detection_metrics.py`).

# %% tags=["nbval-ignore-output"]
results = {name: task.evaluate_detector(run.model, val_set) for name, run in runs.items()}
for name, r in results.items():
    print(f"{name:<18} mAP@0.5 {r['map50']:.3f}  mAP@0.5:0.95 {r['map50_95']:.3f}  "
          f"P {r['precision']:.3f}  R {r['recall']:.3f}")
best = max(r["map50"] for r in results.values())
losses = [r["loss"] for r in runs[MODELS[-1]].history if "loss" in r]
assert losses[-1] < losses[0], "training must lower the loss"
# The floor's margin: the spread over CPU kernels and thread counts (results/notebook_variants.json).
if not FULL:
    utils.assert_bound("best held-out mAP@0.5", best, lower=0.55)

# %% tags=["nbval-ignore-output"]
_ = viz_detection.plot_pr_curves({name: r["pr_curves"][0] for name, r in results.items()})

# %% tags=["nbval-ignore-output"]
best_name = max(results, key=lambda n: results[n]["map50"])
picked = [val_set[i] for i in range(3)]
predictions = task.predict(runs[best_name].model, torch.stack([s["image"] for s in picked]), conf_threshold=0.25)
images = [(s["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8) for s in picked]
_ = viz_detection.show_detections(images, predictions, [dict(boxes=s["boxes"]) for s in picked],
                                  [f"{best_name}: held-out SynthRoad frame {i} (green: ground truth)" for i in range(3)])

# %% [markdown]
# ### Real KITTI frames
#
# The same detector on the real KITTI object frames that ship with the library (letterboxed
# to the same input). It never saw a real image; the number below is what SynthRoad training
# alone carries over to real scenes on six frames, not a KITTI benchmark result.

# %% tags=["nbval-ignore-output"]
real = DetectionDataset(sample_path("kitti_object"), SIZE, **moderate)
real_samples = [real[i] for i in range(len(real))]
real_pred = task.predict(runs[best_name].model, torch.stack([s["image"] for s in real_samples]))
real_map = mean_average_precision(real_pred, [dict(boxes=s["boxes"], labels=s["labels"]) for s in real_samples])
print(f"{best_name} on {len(real)} real KITTI frames: mAP@0.5 {real_map['map50']:.3f}")
shown = [{k: v[p["scores"] > 0.25] for k, v in p.items()} for p in real_pred[:3]]
_ = viz_detection.show_detections([(s["image"].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
                                   for s in real_samples[:3]], shown, [dict(boxes=s["boxes"]) for s in real_samples[:3]])

# %% [markdown]
# ## Speed
#
# Table 4.7's FPS column was measured on a K80 GPU. Here: images per second of the fused
# model's forward pass at batch 1 on this CPU (NMS not included). The figure depends on the
# machine and its load; it is printed but not compared between runs.

# %%
for name, run in runs.items():
    fps = images_per_second(run.model, SIZE, batch_size=1, iterations=10)
    print(f"{name:<18} one image in {1000 / fps:.0f} ms wall")  # the ' wall' suffix: nbval masks timings

# %% [markdown]
# ## Table 4.7: the YOLOv5 variants at an equal budget
#
# Training every variant for several seeds does not fit in this notebook, so a script does it
# and writes `results/detection_ablation.json` with the exact command, seeds, versions and
# machine:
#
# ```
# python -m thesislib detect ablation --out results/detection_ablation.json
# ```
#
# First, a two-step run of the same script proves it still works (its numbers mean nothing):

# %%
smoke = ablation.run_ablation(dataclasses.replace(ablation.AblationConfig(), variants=("-cbam-tr",), seeds=(0,),
                                                  steps=2, batch_size=2, train_frames=4, val_frames=2,
                                                  fps_iterations=1))
print([(r["name"], r["params"]) for r in smoke["runs"]])

# %%
if not Path(ABLATION_FILE).exists():
    print(f"{ABLATION_FILE} has not been generated yet: run the command above, then re-execute this page.")
report = json.loads(Path(ABLATION_FILE).read_text()) if Path(ABLATION_FILE).exists() else smoke
cfg = report["config"]
print("command:", report["command"])
print(f"budget: {cfg['steps']} steps of batch {cfg['batch_size']}, {cfg['optimizer']} lr {cfg['lr']}, "
      f"yolov5{cfg['size_letter']} variants, {cfg['train_frames']} training / {cfg['val_frames']} held-out frames "
      f"of {cfg['image_size'][0]} x {cfg['image_size'][1]}, seeds {cfg['seeds']}")
if report is not smoke:
    print("machine:", report["environment"]["platform"], "| torch", report["environment"]["torch"])

# %%
rows = ablation.summary_rows(report)
print("thesis: Auckland frames, K80 GPU, FPS at batch 16; ours: SynthRoad, this CPU, FPS of one image at "
      f"{cfg['image_size'][0]} x {cfg['image_size'][1]}")
print(f"{'method':<34}{'thesis mAP50':>13}{'50:95':>7}{'FPS':>5}{'ours mAP50':>15}{'ours 50:95':>15}{'FPS':>6}"
      f"{'Δ50 vs YOLOv5':>16}")
for name in ("SSD", "YOLOv4"):
    print(f"{name:<34}{ablation.THESIS_TABLE_4_7[name][0]:>13.2f}{ablation.THESIS_TABLE_4_7[name][1]:>7.2f}"
          f"{ablation.THESIS_TABLE_4_7[name][2]:>5}{'not re-implemented':>30}")
for r in rows:
    thesis = ablation.THESIS_TABLE_4_7.get(r["thesis_name"], (float("nan"),) * 3)
    delta = f"{r['delta_map50']:+.3f}±{r['delta_map50_std']:.3f}" if r["variant"] else ""
    print(f"{r['thesis_name']:<34}{thesis[0]:>13.2f}{thesis[1]:>7.2f}{thesis[2]:>5.0f}"
          f"{r['map50']:>9.3f}±{r['map50_std']:.3f}{r['map50_95']:>9.3f}±{r['map50_95_std']:.3f}{r['fps']:>6.0f}"
          f"{delta:>16}")
print("\nΔ mAP@0.5, paired with plain YOLOv5 of the same seed:")
for r in rows[1:]:
    if not np.isfinite(r["delta_map50_std"]):
        print(f"  {r['thesis_name']:<34} one seed: no spread to compare with")
        continue
    beyond = abs(r["delta_map50"]) > 2 * r["delta_map50_std"]
    print(f"  {r['thesis_name']:<34} {r['delta_map50']:+.3f} ± {r['delta_map50_std']:.3f}: "
          f"{'larger' if beyond else 'not larger'} than twice its spread over seeds")

# %%
_ = viz_detection.plot_ablation(rows)

# %% [markdown]
# The FPS columns do not compare: the thesis times a K80 at batch 16, we time one image on a
# CPU core, where the attention modules' small kernels cost more than their FLOPs suggest.
# With two seeds the spread is a rough guide, but it is the only honest one: the thesis'
# gaps between its variants (about 1 point of mAP@0.5) are far smaller than what a change of
# seed does to a detector trained for minutes, and the verdicts above say which of our
# differences stand out of that noise.
#
# ## Results beside the thesis
#
# | | thesis (Table 4.7, Auckland, 150 epochs, K80) | ours (this notebook, SynthRoad, CPU) |
# |---|---|---|
# | data | 2,250 training / 750 test real frames | SynthRoad frames at 128 × 416 (see above) |
# | budget | 150 epochs, batch 16, Adam 1e-4 | `STEPS` steps of batch 8 on `N_TRAIN` frames (printed with the training), Adam 3e-3 with warm-up and cosine decay |
# | models | yolov5s-sized | width 0.125 (≈ 0.5 M parameters) |
#
# The printed table above puts every number side by side. Our mAPs are lower than the
# thesis' 95–99 % because the budget is a few CPU minutes instead of 150 GPU epochs, the
# model has a fourteenth of yolov5s' parameters, and the input is a third of KITTI's resolution, where
# many vehicles are a dozen pixels tall. The ablation rows come from
# `results/detection_ablation.json` when it exists; where the page says it has not been
# generated, the row shown is the two-step smoke run and its numbers mean nothing: run the
# ablation command and re-execute the page to compare the variants and their spread.
#
# ## Summary
#
# * YOLOv5 v5.0 is rebuilt exactly (7,276,605 parameters for yolov5s, 7,266,973 fused,
#   17.0 GFLOPs at 640); every thesis variant is a config field, built by name.
# * Boxes decode as Eq. 3.8–3.11; the shape rule and the neighbour cells give about three
#   times as many positives; the loss is CIoU + BCE as in §3.1.3.
# * mAP@0.5 and mAP@0.5:0.95 are COCO's, checked against pycocotools.
# * The detector trained here on SynthRoad is what the tracking half of the chapter uses.
