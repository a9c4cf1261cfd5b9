"""Chapter 3: depth models, losses and the KITTI metrics, checked against independent code
(monodepth2's formulas written out here, skimage's SSIM, torchvision's DenseNet-169)."""
import dataclasses
import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity
from torchvision.models import densenet169

from thesislib import models, study, utils
from thesislib.config import ConfigError
from thesislib.data import depth as depth_data
from thesislib.data.paths import sample_path
from thesislib.engine import TrainConfig
from thesislib.losses import depth as L
from thesislib.metrics.depth import DEPTH_METRICS, DepthErrorAccumulator, depth_errors
from thesislib.models.depth import DenseNetEncoder, SwinDepth, SwinDepthConfig, ThesisDecoder
from thesislib.study import StudyError
from thesislib.tasks import depth as task
from thesislib.tasks import depth_study as study_task

MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0


# --- an independent implementation: monodepth2's evaluate_depth.py, written out -------------
def _monodepth2_errors(gt, pred):
    thresh = np.maximum((gt / pred), (pred / gt))
    a1, a2, a3 = (thresh < 1.25).mean(), (thresh < 1.25 ** 2).mean(), (thresh < 1.25 ** 3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return dict(abs_rel=abs_rel, sq_rel=sq_rel, rmse=rmse, rmse_log=rmse_log, a1=a1, a2=a2, a3=a3)


def _monodepth2_image(gt_depth, pred_depth, crop_fractions, median, user_mask):
    gt_height, gt_width = gt_depth.shape
    mask = np.logical_and(gt_depth > MIN_DEPTH, gt_depth < MAX_DEPTH)
    if crop_fractions is not None:
        crop = np.array([crop_fractions[0] * gt_height, crop_fractions[1] * gt_height,
                         crop_fractions[2] * gt_width, crop_fractions[3] * gt_width]).astype(np.int32)
        crop_mask = np.zeros(mask.shape)
        crop_mask[crop[0]:crop[1], crop[2]:crop[3]] = 1
        mask = np.logical_and(mask, crop_mask)
    if user_mask is not None:
        mask = np.logical_and(mask, user_mask)
    pred_depth, gt_depth = pred_depth[mask], gt_depth[mask]
    if median:
        pred_depth = pred_depth * (np.median(gt_depth) / np.median(pred_depth))
    pred_depth = pred_depth.copy()
    pred_depth[pred_depth < MIN_DEPTH] = MIN_DEPTH
    pred_depth[pred_depth > MAX_DEPTH] = MAX_DEPTH
    return _monodepth2_errors(gt_depth, pred_depth)


GARG = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
EIGEN = (0.3324324, 0.91351351, 0.0359477, 0.96405229)  # BTS's eigen_crop


def _random_pair(rng, shape=(75, 248)):
    gt = rng.uniform(0.5, 95.0, shape)
    gt[rng.random(shape) < 0.6] = 0.0  # sparse, like projected lidar
    pred = gt * rng.uniform(0.7, 1.4, shape) + rng.normal(0, 1, shape)
    pred[rng.random(shape) < 0.05] = rng.uniform(-5, 0, 1)  # non-positive: clamped
    pred[rng.random(shape) < 0.05] = 150.0  # beyond the cap: clamped
    return gt, pred


@pytest.mark.parametrize("crop,fractions", [(None, None), ("garg", GARG), ("eigen", EIGEN)])
@pytest.mark.parametrize("median", [False, True])
@pytest.mark.parametrize("with_mask", [False, True])
def test_depth_errors_match_monodepth2(crop, fractions, median, with_mask):
    rng = np.random.default_rng(0)
    gt, pred = _random_pair(rng)
    user_mask = rng.random(gt.shape) < 0.7 if with_mask else None
    ours = depth_errors(gt, pred, mask=user_mask, crop=crop, median_scaling=median)
    reference = _monodepth2_image(gt, pred, fractions, median, user_mask)
    for key, value in reference.items():
        assert ours[key] == pytest.approx(value, abs=1e-6, rel=1e-6), key


def test_accumulator_averages_per_image_not_per_pixel():
    rng = np.random.default_rng(1)
    pairs = [_random_pair(rng) for _ in range(3)]
    pairs[1][0][:, :100] = 0  # fewer valid pixels: per-pixel pooling would weight it less
    acc = DepthErrorAccumulator(crop="garg")
    acc.update(np.stack([g for g, _ in pairs])[:, None], torch.tensor(np.stack([p for _, p in pairs]))[:, None])
    acc.update(np.zeros((75, 248)), np.ones((75, 248)))  # no valid pixel: skipped, not NaN
    expected = [_monodepth2_image(g, p, GARG, False, None) for g, p in pairs]
    result = acc.compute()
    assert acc.skipped == 1 and len(acc.per_image) == 3
    for key in result:
        assert result[key] == pytest.approx(np.mean([e[key] for e in expected]), abs=1e-9)


def test_depth_errors_hand_worked():
    gt = np.array([[10.0, 20.0], [0.0, np.nan]])
    pred = np.array([[12.0, 20.0], [5.0, 5.0]])
    e = depth_errors(gt, pred)  # scored: (10, 12) and (20, 20)
    assert e["abs_rel"] == pytest.approx((0.2 + 0.0) / 2)
    assert e["sq_rel"] == pytest.approx((4 / 10) / 2)
    assert e["rmse"] == pytest.approx(np.sqrt(2.0))
    assert e["a1"] == 1.0 and e["a3"] == 1.0


def test_depth_errors_refuse_bad_input():
    gt = np.full((4, 4), 10.0)
    with pytest.raises(ValueError, match="same"):
        depth_errors(gt, np.ones((4, 5)))
    with pytest.raises(ValueError, match="no valid"):
        depth_errors(np.zeros((4, 4)), np.ones((4, 4)))
    with pytest.raises(ValueError, match="no valid"):
        depth_errors(gt, gt, mask=np.zeros((4, 4), bool))
    with pytest.raises(ValueError, match="NaN"):
        depth_errors(gt, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="crop"):
        depth_errors(gt, gt, crop="kitti")
    assert depth_errors(gt, -np.ones((4, 4)))["a3"] == 0.0  # ≤ 0 clamps to min_depth: finite


# --- losses ------------------------------------------------------------------------------
def test_ssim_matches_skimage():
    rng = np.random.default_rng(2)
    a = rng.random((40, 52))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    _, full = structural_similarity(a, b, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                    use_sample_covariance=False, full=True)
    ours = L.ssim(torch.tensor(a)[None, None], torch.tensor(b)[None, None], data_range=1.0)[0, 0]
    np.testing.assert_allclose(ours.numpy(), full[5:-5, 5:-5], atol=1e-10)


def test_pixel_losses_hand_worked_with_mask():
    pred = torch.tensor([[[1.0, 2.0], [3.0, 10.0]]])
    target = torch.tensor([[[1.5, 2.0], [1.0, 0.0]]])
    mask = torch.tensor([[[True, True], [True, False]]])
    assert L.l1_loss(pred, target, mask) == pytest.approx((0.5 + 0 + 2) / 3)
    assert L.l2_loss(pred, target, mask) == pytest.approx((0.25 + 0 + 4) / 3)
    # BerHu: c = 0.2 * max|e| = 0.4; |e| = 0.5 and 2 are above c
    c = 0.4
    expected = ((0.25 + c * c) / (2 * c) + 0 + (4 + c * c) / (2 * c)) / 3
    assert L.berhu_loss(pred, target, mask) == pytest.approx(expected)
    expected_log = (abs(np.log(1.0 / 1.5)) + 0 + np.log(3.0)) / 3
    assert L.log_l1_loss(pred, target, mask) == pytest.approx(expected_log)
    with pytest.raises(ValueError, match="no valid"):
        L.l1_loss(pred, target, torch.zeros_like(mask))
    with pytest.raises(ValueError, match="shape"):
        L.l1_loss(pred, target[..., :1])


def test_gradient_and_ssim_losses_ignore_invalid_pixels():
    utils.seed_everything(0)
    target = torch.rand(1, 1, 24, 24) * 0.5 + 0.2
    pred = target.clone().requires_grad_(True)
    mask = torch.rand(1, 1, 24, 24) > 0.5
    corrupted = torch.where(mask, target, torch.full_like(target, 99.0))  # garbage where invalid
    for loss in (L.gradient_loss, L.ssim_loss):
        value = loss(pred, corrupted, mask)
        assert value.item() == pytest.approx(0.0, abs=1e-6), loss.__name__
    loss, terms = L.densedepth_loss(pred * 80, target * 80 + 1.0)
    assert terms["l1"] == pytest.approx(1 / 80, rel=1e-5) and loss.item() > 0.1 * terms["l1"]
    loss.backward()
    assert torch.isfinite(pred.grad).all()


# --- models ------------------------------------------------------------------------------
def test_densedepth_169_parameter_count():
    model = models.create("densedepth-169")
    encoder = utils.count_parameters(model.encoder)
    assert encoder == utils.count_parameters(densenet169(weights=None).features) == 12_484_480
    assert utils.count_parameters(model) == 42_657_689  # DenseDepth reports about 42.6 M
    assert [f["channels"] for f in model.encoder.feature_info] == [64, 64, 128, 256, 1664]


def test_densenet_encoder_feature_info():
    encoder = DenseNetEncoder(growth_rate=12, block_config=(2, 4, 8, 6), num_init_features=32).eval()
    with torch.no_grad():
        features = encoder.forward_features(torch.randn(1, 3, 64, 96))
    for f, spec in zip(features, encoder.feature_info):
        assert f.shape[1:] == (spec["channels"], 64 // spec["stride"], 96 // spec["stride"])


def test_swin_depth_t_encoder_is_swin_t_and_decoder_as_thesis():
    model = models.create("swin-depth-t")
    # Swin-T without its 1000-class head and final norm: 28,288,354 - 769,000 - 1,536
    assert utils.count_parameters(model.encoder) == 28_288_354 - 768 * 1000 - 1000 - 2 * 768
    ups = [m.out_channels for m in model.decoder.ups]
    assert ups == [512, 256, 128, 64] and model.decoder.head.kernel_size == (1, 1)
    assert not model.config.skips  # the thesis' plain deconvolution stack is the default


@pytest.mark.parametrize("skips", [False, True])
def test_swin_depth_output_range_and_skips(skips):
    model = models.create("swin-depth-n", skips=skips).eval()
    with torch.no_grad():
        y = model(torch.randn(2, 3, 96, 160) * 5)
    assert y.shape == (2, 1, 48, 80)
    assert (y > 0).all() and (y <= model.config.max_depth).all()
    decoder = ThesisDecoder([8, 16, 32, 64], (32, 16, 8, 4), skips=skips)
    assert decoder.convs[0].in_channels == (32 + 32 if skips else 32)
    assert decoder.convs[3].in_channels == 4  # no encoder level at stride 2


@pytest.mark.parametrize("deconv_relu", [True, False])
def test_thesis_decoder_layers_with_and_without_the_deconv_relu(deconv_relu):
    # §3.1.2 as written: deconvolution, then a 3x3 convolution with ReLU; the registered models
    # add a ReLU after each deconvolution (deconv_relu=True, our departure, same parameters).
    torch.manual_seed(0)
    decoder = ThesisDecoder([8, 16, 32, 64], (32, 16, 8, 4), deconv_relu=deconv_relu).eval()
    features = [torch.randn(1, c, 32 // s, 64 // s) for c, s in zip((8, 16, 32, 64), (1, 2, 4, 8))]
    x = features[-1]
    for up, conv in zip(decoder.ups, decoder.convs):
        x = up(x)
        x = torch.relu(conv(torch.relu(x) if deconv_relu else x))
    with torch.no_grad():
        torch.testing.assert_close(decoder(features), decoder.head(x).detach())
    assert models.create("swin-depth-n").config.deconv_relu  # every registered name keeps it
    assert (utils.count_parameters(models.create("swin-depth-n", deconv_relu=False))
            == utils.count_parameters(models.create("swin-depth-n")))


def test_swin_depth_rejects_bad_sizes():
    model = SwinDepth(SwinDepthConfig(encoder=models.swin.replace(models.swin.SWIN_NANO, num_classes=0),
                                      decoder_channels=(16, 16, 16, 16)))
    with pytest.raises(AssertionError, match="multiples of 32"):
        model(torch.randn(1, 3, 96, 100))


# --- data and task glue --------------------------------------------------------------------
def test_real_kitti_samples_load_with_sparse_depth():
    pairs = depth_data.pairs_from_folders(sample_path("kitti_depth", "metric3d_kitti_demo"))
    dense = depth_data.DepthPairs(pairs, size=(96, 320))
    item = dense[0]
    assert item["image"].shape == (3, 96, 320) and item["depth"].shape == (1, 375, 1242)
    assert 0.1 < item["mask"].float().mean() < 0.3  # KITTI annotated depth: ~20 % valid
    lidar = depth_data.KittiLidarDepth(sample_path("kitti_object"), size=(96, 320))
    item = lidar[4]
    assert 0.02 < item["mask"].float().mean() < 0.08  # one raw scan: ~4 % of the pixels
    assert float(item["depth"][item["mask"]].max()) > 30


def test_training_reduces_the_loss_and_evaluate_scores():
    train_set, test_set = task.synthroad_splits((64, 96), n_train=4, n_test=2)
    config = task.DepthTrainConfig(model="swin-depth-n-skips", size=(64, 96),
                                   train=task.ThesisTrainConfig(max_steps=6, batch_size=4, lr=2e-3, log_every=2,
                                                                progress=False))
    model, history, _ = task.train(config, train_set)
    assert model.config.skips and len(history) == 3
    assert history[-1]["loss"] < history[0]["loss"]  # one batch, seen six times
    means, acc = task.evaluate(model, test_set)
    assert len(acc.per_image) == 2 and all(np.isfinite(v) for v in means.values())


def test_decoder_variants_are_registered_names():
    plain, skips, written = (models.create(n).config for n in
                             ("swin-depth-n", "swin-depth-n-skips", "swin-depth-n-skips-no-deconv-relu"))
    assert (plain.skips, skips.skips, written.skips) == (False, True, True)
    assert plain.deconv_relu and skips.deconv_relu and not written.deconv_relu
    assert set(study_task.DepthStudy().models) <= set(models.available(task="depth"))
    for bad in (dict(model="swin-depth-n+skips"), dict(model="unet"), dict(loss="l3"), dict(size=(64, 100))):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            task.DepthTrainConfig(**bad)


def test_study_train_config_is_the_old_run_ablation_one():
    # run_ablation's TrainConfig before the study pipeline, field by field (warm-up max_steps // 20)
    cfg = study_task.DepthStudy()
    for steps, eval_every in ((2400, 600), (1000, 250), (2, 1), (7, 0)):
        run = dataclasses.replace(cfg, steps=steps, eval_every=eval_every).run_config("densedepth-n", 2)
        old = TrainConfig(max_steps=steps, batch_size=4, lr=2e-3, lr_schedule="cosine", warmup_steps=steps // 20,
                          final_lr_ratio=0.05, optimizer="adam", seed=2, eval_every=eval_every,
                          log_every=math.gcd(eval_every or steps, 10), checkpoint_dir=None,
                          checkpoint_every=max(steps, 1), progress=False, resume=False)
        assert dataclasses.asdict(run.train) == dataclasses.asdict(old) and (run.model, run.size, run.loss) == ("densedepth-n", (64, 224), "log_l1")
    assert (cfg.models, cfg.seeds, cfg.n_train, cfg.n_test) == (
        ("swin-depth-n", "swin-depth-n-skips", "densedepth-n"), (0, 1, 2), 800, 30)
    assert cfg.run_config("swin-depth-n", 0, checkpoint_dir="ck").train.resume


TINY_STUDY = study_task.DepthStudy(models=("densedepth-n", "swin-depth-n-skips"), seeds=(0, 1), steps=2, eval_every=1,
                             size=(64, 96), n_train=4, n_test=2, batch_size=2)


def test_study_writes_resumes_and_summarizes(tmp_path, monkeypatch):
    out = tmp_path / "depth.json"
    first = study_task.run_study(dataclasses.replace(TINY_STUDY, seeds=(0,)), out)
    with pytest.raises(StudyError, match="config"):  # another config: nothing overwritten
        study_task.run_study(TINY_STUDY, out)
    out.unlink()
    study_task.run_study(TINY_STUDY, out)
    trained = []
    real_train = task.train
    monkeypatch.setattr(task, "train", lambda config, *a: trained.append(config) or real_train(config, *a))
    report = study_task.run_study(TINY_STUDY, out)  # every run in the file: nothing retrained
    assert trained == [] and report["runs"] == study.load(out, study="depth")["runs"]
    assert [(r["model"], r["seed"]) for r in report["runs"]] == [
        ("densedepth-n", 0), ("densedepth-n", 1), ("swin-depth-n-skips", 0), ("swin-depth-n-skips", 1)]
    assert [e["step"] for e in report["runs"][0]["evaluations"]] == [1, 2]
    assert report["runs"][0]["evaluations"] == first["runs"][0]["evaluations"]  # a seed repeats its run
    assert report["common"]["parameters"]["densedepth-n"] == utils.count_parameters(models.create("densedepth-n"))
    summary = study_task.summarize(report["runs"])
    assert set(summary) == {(m, s) for m in TINY_STUDY.models for s in (1, 2)}
    values = [r["evaluations"][1]["abs_rel"] for r in report["runs"][:2]]
    assert summary[("densedepth-n", 2)]["abs_rel"] == (np.mean(values), np.std(values, ddof=1), 2)
    gaps = study_task.paired_gaps(report["runs"], "swin-depth-n-skips", "densedepth-n")
    assert list(gaps) == [1, 2] and gaps[2].seeds == 2


def test_paired_gaps_pair_by_seed():
    runs = [dict(model=m, seed=s, evaluations=[dict(step=10, abs_rel=v)])
            for m, s, v in [("a", 0, 0.30), ("a", 1, 0.20), ("b", 0, 0.25), ("b", 1, 0.10), ("b", 2, 0.9)]]
    gap = study_task.paired_gaps(runs, "a", "b")[10]
    assert gap.seeds == 2 and gap.delta == pytest.approx(0.075) and gap.std == pytest.approx(np.std([0.05, 0.10], ddof=1))
    with pytest.raises(ValueError, match="both"):
        study_task.paired_gaps(runs, "a", "c")


def test_thesis_depth_tables():
    # Table 4.6's columns share Table 4.5's metrics; the thesis trains 30 epochs (§4.1.2), and
    # its 30-epoch row of Table 4.5 is not Table 4.6's "Ours" (the notebook prints both)
    assert set(task.THESIS_TABLE_4_6["Ours"]) == set(task.THESIS_TABLE_4_5[30]) == {"loss", *DEPTH_METRICS}
    assert task.THESIS_TABLE_4_5[30]["rmse"] != task.THESIS_TABLE_4_6["Ours"]["rmse"]
    for row in task.PUBLISHED_KITTI.values():
        assert set(row) == {"source", *DEPTH_METRICS}
