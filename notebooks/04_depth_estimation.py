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
# # Monocular depth: a Swin-Transformer encoder with a CNN decoder, against DenseDepth
#
# The thesis' depth network (§3.1.2, Fig. 3.6) puts a Swin Transformer
# {cite}`liu2021swin` in front of a plain CNN decoder and compares it with DenseDepth
# {cite}`alhashim2018densedepth`, a DenseNet-169 {cite}`huang2017densenet` encoder with an
# up-sampling decoder, on KITTI {cite}`geiger2012kitti` (Tables 4.5, 4.6). It reports
# abs_rel 0.117 against DenseDepth's 0.125 and sharper detail on thin objects (trees, signs;
# Figs. 5.10–5.12). After this notebook you can
#
# * explain window attention, the cyclic shift and its mask, and check them against timm;
# * build both networks by name and count their parameters against the references;
# * train both on SynthRoad with the same budget and seed, and score them with the KITTI
#   protocol (Eq. 3.39–3.42, δ thresholds, per-image averaging, Garg crop, 80 m cap);
# * read depth maps and error maps, per semantic class, and see what happens on real KITTI.

# %% tags=["parameters"]
# Parameters: the defaults run on a laptop CPU in minutes. FULL selects the thesis' settings
# (Swin-T and DenseNet-169 at 320×1024, Adam lr 1e-4, batch 1, 30 epochs of 3,500 frames, §4.1.2)
# and reads real KITTI from KITTI_ROOT (a folder with rgb/ + depth/ 16-bit PNGs, see the CLI).
FULL = False
SEED = 0
KITTI_ROOT = None  # e.g. "/data/kitti_depth"; None: SynthRoad for training, the bundled samples for evaluation
SIZE = (320, 1024) if FULL else (64, 224)  # (H, W), multiples of 32, KITTI's aspect ratio
# "+skips": the Swin decoder also takes the encoder's stride-16/8/4 features (see below)
MODELS = ("swin-depth-t+skips", "densedepth-169") if FULL else ("swin-depth-n+skips", "densedepth-n")
N_TRAIN, N_TEST = (3500, 1500) if FULL else (800, 30)
STEPS = 30 * 3500 if FULL else 1000
BATCH, LR = (1, 1e-4) if FULL else (4, 2e-3)
# The thesis names no schedule; the CPU run warms up over 5 % of the steps, then decays along a cosine.
SCHEDULE = dict() if FULL else dict(lr_schedule="cosine", warmup_steps=STEPS // 20, final_lr_ratio=0.05)
EVAL_EVERY = 3500 * 5 if FULL else 250  # the Table 4.5 sweep: scores at several budgets
LOSS = "log_l1"

# %%
import inspect
import json
from pathlib import Path

import numpy as np
import timm
import torch

from thesislib import models, utils, viz_depth
from thesislib.data import sample_path
from thesislib.data import depth as depth_data
from thesislib.metrics.depth import DEPTH_METRICS
from thesislib.models import swin
from thesislib.models.swin_convert import convert_timm_swin
from thesislib.tasks import depth as task

utils.seed_everything(SEED)
utils.set_deterministic(True, threads=utils.default_threads())

# %% [markdown]
# ## The encoder: windows, shifts and a mask (§3.1.2, Eq. 3.25–3.28)
#
# A Swin block attends only inside non-overlapping $M \times M$ windows (W-MSA), so its cost
# grows linearly with the image instead of quadratically. The next block shifts the window
# grid by $\lfloor M/2 \rfloor$ (SW-MSA), so information crosses window borders. Rather than
# padding the shifted windows, the feature map is rolled cyclically and a mask blocks the
# pairs of tokens that the roll brought together from opposite image borders:
#
# $$\hat{Z}^l = \text{W-MSA}(\text{LN}(Z^{l-1})) + Z^{l-1}, \qquad Z^l = \text{MLP}(\text{LN}(\hat{Z}^l)) + \hat{Z}^l,$$
# $$\hat{Z}^{l+1} = \text{SW-MSA}(\text{LN}(Z^l)) + Z^l, \qquad Z^{l+1} = \text{MLP}(\text{LN}(\hat{Z}^{l+1})) + \hat{Z}^{l+1}.$$
#
# Inside a window, attention adds a learned bias $B$ indexed by the relative offset of the
# two tokens: $\text{softmax}(QK^\top/\sqrt{d} + B)\,V$. Below, an 8×8 map with $M = 4$.

# %%
fig = viz_depth.show_shifted_windows(H=8, W=8, window=4)

# %% [markdown]
# The library's one implementation of this (`thesislib.models.swin`, also used by the YOLO
# `-tr` heads) pads any feature size to the window multiple, masks the padding too, and
# shrinks the window where the map is smaller. Its attention step:

# %%
print(inspect.getsource(swin.SwinTransformerBlock._attention))

# %% [markdown]
# Is it the real Swin Transformer? timm's `swin_tiny_patch4_window7_224` with random weights,
# mapped name by name into ours (`convert_timm_swin` checks every shape), must give the same
# four feature maps and logits. The test suite checks this to $10^{-5}$ at 224×224.

# %%
reference = timm.create_model("swin_tiny_patch4_window7_224", pretrained=False).eval()
ours = models.create("swin-t").eval()
ours.load_state_dict(convert_timm_swin(reference.state_dict(), ours), strict=True)
x = torch.randn(1, 3, 224, 224)
with torch.no_grad():
    pairs = zip(ours.forward_features(x), reference.forward_intermediates(x, intermediates_only=True))
    worst = max(float((a - b).abs().max()) for a, b in pairs)
    logits_agree = torch.allclose(ours(x), reference(x), atol=1e-5)
print(f"parameters: thesislib swin-t {utils.count_parameters(ours):,}, timm {utils.count_parameters(reference):,}")
print(f"features agree to 1e-5: {worst < 1e-5}; logits agree to 1e-5: {logits_agree}")
assert worst < 1e-5 and logits_agree
del reference, ours

# %% [markdown]
# ## The two networks
#
# **Ours** (§3.1.2): the Swin encoder, then four 2×2 stride-2 deconvolutions, each followed
# by a 3×3 convolution with ReLU, with 512 → 256 → 128 → 64 features, and a 1×1 convolution
# to depth. The thesis does not say whether the decoder sees the encoder's earlier stages;
# it describes a plain stack, which is our default (`skips=False`), and `skips=True` adds
# the stride-16/8/4 features after each deconvolution. **DenseDepth**: DenseNet-169, a 1×1
# convolution, four bilinear ×2 blocks with skip connections and two 3×3 convolutions with
# LeakyReLU(0.2) each. Both predict at half resolution; depth in metres is
# $d = d_{min} + (d_{max} - d_{min})\,\sigma(z)$ with $d_{max} = 80$ m, the evaluation cap.
#
# This notebook trains the Swin model *with* skips: trained from scratch for a few thousand
# steps, the plain stack must rebuild a 64×224 map from 2×7 tokens and learns more slowly
# (the results file below compares both over three seeds).

# %%
print(f"{'model':<20} {'parameters':>12}  reference")
for label, ref in [("swin-t", "28,288,354 (timm Swin-T)"), ("swin-depth-t", "Swin-T encoder + thesis decoder"),
                   ("swin-depth-t+skips", "the same with encoder skips"), ("densedepth-169", "about 42.6 M (DenseDepth)"),
                   ("swin-depth-n", "CPU-sized"), ("swin-depth-n+skips", "CPU-sized, trained below"),
                   ("densedepth-n", "CPU-sized, trained below")]:
    name, _, option = label.partition("+")
    net = models.create(name, **({"skips": True} if option else {}))
    print(f"{label:<20} {utils.count_parameters(net):>12,}  {ref}")

# %% [markdown]
# ## Data: SynthRoad through the KITTI reader
#
# SynthRoad frames are written as a KITTI object dataset (16-bit depth PNGs in `depth_2/`,
# sky stored as 0 = no measurement, as in KITTI) and read back with the same reader that
# reads real KITTI. Training and held-out frames are disjoint scenes.

# %%
if KITTI_ROOT is None:
    train_set, test_set = task.synthroad_splits(SIZE, N_TRAIN, N_TEST, seed=SEED)
else:  # the thesis' 7:3 split of real KITTI frames (§4.2.2)
    pairs = depth_data.pairs_from_folders(KITTI_ROOT)
    cut = int(0.7 * len(pairs))
    train_set = depth_data.DepthPairs(pairs[:cut], SIZE, depth_size=SIZE)
    test_set = depth_data.DepthPairs(pairs[cut:], SIZE)
example = test_set[0]
valid = example["mask"].float().mean().item()
print(f"{len(train_set)} training and {len(test_set)} held-out frames of {SIZE[0]}x{SIZE[1]}; "
      f"{valid:.0%} of the first held-out frame's pixels have depth")
fig = viz_depth.show_depth_comparison(test_set.rgb(0), example["depth"][0].numpy(), {})

# %% [markdown]
# ## Training both networks with the same budget and seed
#
# The thesis trains with Adam (lr $10^{-4}$, batch 1, 30 epochs; §4.1.2) but does not name
# its loss; §2.2 discusses L1 (Eq. 2.2), L2 (Eq. 2.3), BerHu and SSIM (Eq. 2.4), all in
# `thesislib.losses.depth` together with DenseDepth's combination (`LOSS = "densedepth"`).
# Both networks train here with an L1 on log depth, $\frac{1}{N}\sum_i |\log d_i^* - \log d_i|$,
# which charges an error by its ratio, as abs_rel and δ score it (in short trial runs from
# scratch it learned no slower than DenseDepth's loss), on the same frames in the same
# order, from the same seed. A larger learning rate than the thesis', warmed up and decayed
# along a cosine, makes up for the short run. The page trains for `STEPS` steps, what fits
# its few minutes on a laptop CPU; the results file below trains the same models longer.
# One cell per network, so that no cell runs for long on a slow machine.

# %% tags=["nbval-ignore-output"]
histories, trained, seconds = {}, {}, {}
runs = {name: task.labelled_run(name, size=SIZE, max_steps=STEPS, batch_size=BATCH, lr=LR, seed=SEED,
                                eval_every=EVAL_EVERY, loss=LOSS, **SCHEDULE) for name in MODELS}
name = MODELS[0]
trained[name], histories[name], seconds[name] = task.train(runs[name], train_set, test_set)
print(f"{name}: trained in {seconds[name]:.0f} s wall, final training loss {histories[name][-1]['loss']:.3f}")

# %% tags=["nbval-ignore-output"]
name = MODELS[1]
trained[name], histories[name], seconds[name] = task.train(runs[name], train_set, test_set)
print(f"{name}: trained in {seconds[name]:.0f} s wall, final training loss {histories[name][-1]['loss']:.3f}")
fig = viz_depth.show_training_curves(histories, keys=("loss", "eval_abs_rel"))

# %% [markdown]
# ## The KITTI metrics (§3.2.3, Eq. 3.39–3.42)
#
# With $d_i$ the ground truth and $d_i^*$ the prediction at the $N$ scored pixels:
#
# $$\text{AbsRel} = \frac{1}{N}\sum \frac{|d_i - d_i^*|}{d_i}, \quad
# \text{SqRel} = \frac{1}{N}\sum \frac{|d_i - d_i^*|^2}{d_i}, \quad
# \text{RMSE} = \sqrt{\tfrac{1}{N}\textstyle\sum |d_i - d_i^*|^2}, \quad
# \text{RMSE}_{log} = \sqrt{\tfrac{1}{N}\textstyle\sum (\log d_i - \log d_i^*)^2},$$
#
# and $a_k$, the share of pixels with $\max(d_i/d_i^*, d_i^*/d_i) < 1.25^k$. The protocol is
# monodepth2's {cite}`godard2019monodepth2`: ground truth in (0.001, 80) m, prediction up-sampled to the ground truth and
# clamped to the same range, metrics per image, then averaged over images.
# `metrics.depth_errors` is tested against monodepth2's formulas to $10^{-6}$.

# %% tags=["nbval-ignore-output"]
scores = {name: task.evaluate(trained[name], test_set) for name in MODELS}
print(f"{'held-out SynthRoad':<20}" + "".join(f"{k:>9}" for k in DEPTH_METRICS))
for name, (means, acc) in scores.items():
    print(f"{name:<20}" + "".join(f"{means[k]:9.3f}" for k in DEPTH_METRICS))
# The chapter's bound on held-out SynthRoad frames (abs_rel: lower is better), its margin from the
# spread over CPU kernels and thread counts (results/notebook_variants.json).
if not FULL:
    utils.assert_bound(f"{MODELS[0]} held-out abs_rel", scores[MODELS[0]][0]["abs_rel"], upper=0.265)

# %% [markdown]
# ### Table 4.5 at our scale: the score against the training budget
#
# The thesis evaluates after 20, 25, 30 and 35 epochs and finds the best scores spread over
# different budgets. The same sweep here reads the held-out scores recorded during training.

# %% tags=["nbval-ignore-output"]
print(f"{'model':<20}{'step':>6}{'epoch':>7}{'loss':>8}" + "".join(f"{k:>9}" for k in DEPTH_METRICS))
for name, history in histories.items():
    for row in (r for r in history if "eval_abs_rel" in r):
        print(f"{name:<20}{row['step']:>6}{row['step'] * BATCH / N_TRAIN:>7.1f}{row['loss']:>8.3f}"
              + "".join(f"{row['eval_' + k]:9.3f}" for k in DEPTH_METRICS))

# %% [markdown]
# ### Seeds: the spread behind a comparison
#
# One run per model cannot tell a real difference from the luck of the seed. The ablation
# script trains the Swin model without and with encoder skips and the small DenseDepth with
# three seeds each, with more frames and steps than this page's (its settings are printed
# below), records the held-out scores at several steps, and writes them with the command,
# versions and machine to `results/depth_ablation.json`. Regenerate it with
# `python -m thesislib depth ablation --out results/depth_ablation.json` (about 20 minutes on
# two idle cores). Mean ± standard deviation over the seeds:

# %%
ablation = json.loads(Path("../results/depth_ablation.json").read_text())
print("command:", ablation["command"])
print("settings:", {k: ablation["settings"][k] for k in ("seeds", "max_steps", "size", "n_train", "lr")})
summary = task.summarize(ablation["rows"])
print(f"{'model':<20}{'step':>6}" + "".join(f"{k:>16}" for k in ("train_loss",) + DEPTH_METRICS))
for (name, step), stats in sorted(summary.items()):
    print(f"{name:<20}{step:>6}" + "".join(f"{m:9.3f} ± {s:.3f}" for m, s in stats.values()))

# %% [markdown]
# and a very short run of the same script, so that the book's tests prove it still works:

# %%
import tempfile

with tempfile.TemporaryDirectory() as tmp:
    short = task.run_ablation(Path(tmp) / "short.json", MODELS, seeds=(0,), max_steps=2, eval_every=1,
                              size=(64, 96), n_train=8, n_test=2, command="notebook: short ablation")
print(f"{len(short['rows'])} rows: models {sorted({r['model'] for r in short['rows']})}, "
      f"steps {sorted({r['step'] for r in short['rows']})}")

# %% [markdown]
# ## Depth maps and where they fail (Fig. 4.8, Figs. 5.10–5.12)
#
# Colour-mapped depth (bright = near) beside the image, and each model's absolute relative
# error $|d - d^*|/d$ per pixel (white: no ground truth, e.g. sky).

# %% tags=["nbval-ignore-output"]
i = 1
item = test_set[i]
with torch.no_grad():
    predictions = {name: viz_depth.to_numpy_depth(task.predict(trained[name].eval(), item["image"][None]))
                   for name in MODELS}
fig = viz_depth.show_depth_comparison(test_set.rgb(i), item["depth"][0].numpy(), predictions)

# %% [markdown]
# The thesis' claim is about thin and small objects: trees, signs, the pedestrian beside a
# car. SynthRoad's semantic labels let us score every class separately over the held-out
# frames (sky has no depth and is left out):

# %% tags=["nbval-ignore-output"]
by_class = {name: task.errors_by_class(trained[name], test_set) for name in MODELS}
classes = list(by_class[MODELS[0]])
print(f"{'abs_rel':<20}" + "".join(f"{c:>14}" for c in classes))
for name, errors in by_class.items():
    print(f"{name:<20}" + "".join(f"{errors[c]['abs_rel']:14.3f}" for c in classes))
print(f"{'pixels':<20}" + "".join(f"{by_class[MODELS[0]][c]['pixels']:14.0f}" for c in classes))
fig = viz_depth.show_errors_by_class({n: {c: e[c]["abs_rel"] for c in classes} for n, e in by_class.items()})

# %% [markdown]
# ## Real KITTI frames
#
# The library ships two kinds of real KITTI depth: three frames of KITTI's *annotated* depth
# (accumulated lidar, about 20 % of the pixels) and six object-benchmark frames whose single
# Velodyne scan we project into the camera (`kitti.lidar_to_depth`, about 4 %). Both are
# scored as the KITTI literature does: Garg crop, ground truth below 80 m, the prediction
# up-sampled to the full 375×1242 frame. Our networks never saw a real image: they learned
# from `N_TRAIN` SynthRoad scenes. With three and six frames, the numbers say how far the
# synthetic road is from the real one, not how good the architectures are.

# %% tags=["nbval-ignore-output"]
real_sets = {
    "KITTI annotated depth (3)": depth_data.DepthPairs(
        depth_data.pairs_from_folders(sample_path("kitti_depth", "metric3d_kitti_demo")), SIZE),
    "KITTI lidar scan (6)": depth_data.KittiLidarDepth(sample_path("kitti_object"), SIZE),
}
real_scores = {}
print(f"{'Garg crop, 80 m':<46}" + "".join(f"{k:>9}" for k in DEPTH_METRICS))
for data_name, dataset in real_sets.items():
    for name in MODELS:
        means, _ = task.evaluate(trained[name], dataset, crop="garg")
        real_scores[(data_name, name)] = means
        print(f"{data_name + ', ' + name:<46}" + "".join(f"{means[k]:9.3f}" for k in DEPTH_METRICS))
    median_scaled, _ = task.evaluate(trained[MODELS[0]], dataset, crop="garg", median_scaling=True)
    print(f"{'  ' + MODELS[0] + ', median-scaled':<46}" + "".join(f"{median_scaled[k]:9.3f}" for k in DEPTH_METRICS))

# %% tags=["nbval-ignore-output"]
real = real_sets["KITTI annotated depth (3)"]
item = real[0]
with torch.no_grad():
    predictions = {name: viz_depth.to_numpy_depth(task.predict(trained[name].eval(), item["image"][None],
                                                               tuple(item["depth"].shape[-2:])))
                   for name in MODELS}
fig = viz_depth.show_depth_comparison(real.rgb(0), item["depth"][0].numpy(), predictions)

# %% [markdown]
# ## Results beside the thesis
#
# Table 4.6 of the thesis (KITTI, 3,500 training frames at 320×1024, 30 epochs, a GPU) next
# to ours (SynthRoad, `N_TRAIN` frames at 64×224, `STEPS` steps of batch 4, a CPU). For scale,
# the published KITTI Eigen-split rows of DenseDepth {cite}`alhashim2018densedepth` (its
# paper's Table 3, pretrained DenseNet-169) and of NeWCRFs {cite}`yuan2022newcrfs` (Swin-L
# encoder, the released model's row in its README), quoted, not reproduced.

# %% tags=["nbval-ignore-output"]
thesis = {"DensDepth (Table 4.6)": dict(a1=0.853, a2=0.959, a3=0.9849, abs_rel=0.125, rmse=4.548, rmse_log=0.188, sq_rel=0.874),
          "Ours (Table 4.6)": dict(a1=0.869, a2=0.962, a3=0.985, abs_rel=0.117, rmse=4.228, rmse_log=0.182, sq_rel=0.745),
          "DenseDepth, KITTI (published)": dict(a1=0.886, a2=0.965, a3=0.986, abs_rel=0.093, rmse=4.170, rmse_log=0.171, sq_rel=0.589),
          "NeWCRFs Swin-L, KITTI (published)": dict(a1=0.975, a2=0.997, a3=0.999, abs_rel=0.0520, rmse=2.0716, rmse_log=0.0780, sq_rel=0.1482)}
rows = dict(thesis)
for name in MODELS:
    rows[f"{name}, SynthRoad (ours)"] = scores[name][0]
    rows[f"{name}, KITTI samples (ours)"] = real_scores[("KITTI annotated depth (3)", name)]
print(f"{'':<42}" + "".join(f"{k:>9}" for k in DEPTH_METRICS))
for label, values in rows.items():
    print(f"{label:<42}" + "".join(f"{values[k]:9.3f}" for k in DEPTH_METRICS))

# %% [markdown]
# ## Summary
#
# * The Swin encoder is the reference architecture: timm's Swin-T weights load name by name
#   and give the same features and logits, with 28,288,354 parameters; `densedepth-169`
#   has 42,657,689, DenseDepth's "about 42.6 M".
# * Trained from scratch on SynthRoad with the same budget, loss, frames and seed (`STEPS`
#   steps of batch 4 on `N_TRAIN` frames on this page), the Swin model stays within the
#   page's asserted bound on held-out frames on every machine measured; the results file
#   trains longer (its settings are printed above), with the spread over three seeds. The
#   per-class table shows where each network errs most; on the thin objects of
#   Figs. 5.10–5.12, trees and signs, read it beside the thesis' claim.
# * At this scale the ranking is the opposite of Table 4.6: the small DenseDepth, a CNN
#   whose convolutions build in locality, is ahead of the Swin model at every evaluated
#   budget in the results file, by more than the spread over seeds. Encoder skips matter
#   far more to the Swin decoder than any other choice we measured: without them (the
#   decoder as §3.1.2 draws it) it stays near 0.3. Transformers are known to need more
#   data or pretraining than CNNs; the thesis' claim is about the pretrained, full-size
#   regime, which this notebook cannot reach on a CPU.
# * On the real KITTI samples both models do worse than on held-out SynthRoad and far worse
#   than the thesis' 0.117. Median scaling does not rescue the Swin model there (the
#   median-scaled rows), so its error on real frames is one of layout, not of a global
#   scale: the ground-plane geometry of SynthRoad's KITTI-like camera transfers, the look
#   of real objects does not. Set `FULL = True` and `KITTI_ROOT` (or run `python -m
#   thesislib depth train --data PATH size=[320,1024] batch_size=1 lr=1e-4`) to train on
#   real data at the thesis' settings.
