"""Distance chapter: metrics against independent computations, distance targets from KITTI
labels (bad values included), the Eq. 3.35 loss term, the pinhole baselines and the task glue."""
import math

import numpy as np
import pytest
import torch

from thesislib import geometry, models
from thesislib.data import SynthRoad
from thesislib.data.detection import DetectionDataset, collate_detection, object_distance
from thesislib.data.kitti_labels import KittiObject, write_object_labels
from thesislib.losses.yolo import YOLOLoss, YOLOLossConfig, build_targets
from thesislib.metrics import distance_report, distance_rmse
from thesislib.tasks import distance as task

SIZE = (64, 192)


# --- metrics ------------------------------------------------------------------------------

def _independent(gt, pred, low, high):
    pairs = [(g, p) for g, p in zip(gt.tolist(), pred.tolist()) if low <= g < high]
    if not pairs:
        return None
    n = len(pairs)
    return (math.sqrt(sum((p - g) ** 2 for g, p in pairs) / n), sum(abs(p - g) for g, p in pairs) / n,
            sum(abs(p - g) / g for g, p in pairs) / n, n)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_rmse_matches_independent_computation_per_bin(seed):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(0.5, 60, 200)
    gt[:3] = [10.0, 20.0, 0.5]  # bin edges: closed on the left
    pred = gt + rng.normal(0, 3, 200)
    out = distance_rmse(gt, pred, bins=(0, 10, 20, math.inf))
    rmse, mae, rel, n = _independent(gt, pred, 0, math.inf)
    assert out["rmse"] == pytest.approx(rmse) and out["mae"] == pytest.approx(mae)
    assert out["rel"] == pytest.approx(rel) and out["count"] == n == 200
    for b, (low, high) in zip(out["per_bin"], [(0, 10), (10, 20), (20, math.inf)]):
        rmse, mae, rel, n = _independent(gt, pred, low, high)
        assert (b["low"], b["high"]) == (low, high)
        assert b["rmse"] == pytest.approx(rmse) and b["mae"] == pytest.approx(mae)
        assert b["rel"] == pytest.approx(rel) and b["count"] == n
    assert sum(b["count"] for b in out["per_bin"]) == 200


def test_distance_rmse_edges_empty_bins_and_bad_input():
    out = distance_rmse(torch.tensor([10.0, 25.0]), torch.tensor([12.0, 25.0]))
    assert [b["count"] for b in out["per_bin"]] == [0, 1, 1]
    assert math.isnan(out["per_bin"][0]["rmse"]) and out["per_bin"][1]["rmse"] == pytest.approx(2.0)
    assert out["rmse"] == pytest.approx(math.sqrt(2.0))
    assert math.isnan(distance_rmse([], [])["rmse"])
    with pytest.raises(ValueError):
        distance_rmse([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        distance_rmse([0.0], [1.0])
    with pytest.raises(ValueError):
        distance_rmse([float("nan")], [1.0])
    with pytest.raises(ValueError):
        distance_rmse([1.0], [1.0], bins=(0, 20, 10))


def test_distance_report_greedy_matching_misses_and_false():
    gt = dict(boxes=torch.tensor([[0.0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60], [70, 0, 80, 10]]),
              labels=torch.tensor([0, 0, 0, 1]), distances=torch.tensor([5.0, 15.0, float("nan"), 30.0]))
    pred = dict(boxes=torch.tensor([[0.0, 0, 10, 10], [1, 1, 10, 10], [20, 20, 30, 31], [50, 50, 60, 60],
                                    [70, 0, 80, 10], [100, 100, 110, 110]]),
                scores=torch.tensor([0.6, 0.9, 0.8, 0.7, 0.5, 0.4]), labels=torch.tensor([0, 0, 0, 0, 0, 0]),
                distances=torch.tensor([7.0, 4.0, 18.0, 40.0, 30.0, 50.0]))
    out = distance_report([pred], [gt])
    # The 0.9 box (IoU 0.81) takes gt 0 before the exact 0.6 box: greedy by score. gt 2 has no
    # distance (matched, unscored); gt 3 is class 1, so the class-0 box on it is false.
    assert (out["matched"], out["unscored"], out["missed"], out["false"]) == (3, 1, 1, 3)
    assert out["count"] == 2 and out["pairs"].tolist() == [[5.0, 4.0], [15.0, 18.0]]
    assert out["rmse"] == pytest.approx(math.sqrt((1 + 9) / 2))
    assert distance_report([pred], [gt], score_threshold=0.85)["matched"] == 1
    # At IoU 0.95 only the exact box matches gt 0, and the 0.9 box (IoU 0.81) is false.
    strict = distance_report([pred], [gt], iou_threshold=0.95)
    assert strict["pairs"].tolist() == [[5.0, 7.0]] and strict["missed"] == 2


# --- distance targets from KITTI labels --------------------------------------------------

def _obj(kind, location, bbox=(10.0, 10.0, 40.0, 30.0)):
    return KittiObject(type=kind, truncated=0.0, occluded=0, alpha=0.0, bbox=bbox, dimensions=(1.5, 1.6, 3.9),
                       location=location, rotation_y=0.0)


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("dist")
    synth = SynthRoad(seed=5, size=SIZE)
    synth.export_kitti(root, 3)
    frames = [synth.frame(i) for i in range(2)]
    write_object_labels(root / "training" / "label_2" / "000002.txt", [
        _obj("Car", (3.0, 1.6, 4.0)), _obj("DontCare", (-1000, -1000, -1000)), _obj("Car", (0.5, 1.6, -2.0)),
        _obj("Van", (0.0, 1.6, 0.0)), _obj("Truck", (1.0, 1.6, 150.0)), _obj("Pedestrian", (1, 1.6, 9.0))])
    return root, frames


def test_object_distance_rules():
    assert object_distance((3.0, 1.6, 4.0)) == 4.0
    assert object_distance((3.0, 0.0, 4.0), "euclidean") == pytest.approx(5.0)
    for location in [(0, 1.6, -2.0), (0, 1.6, 0.0), (-1000, -1000, -1000), (0, 0, float("inf"))]:
        assert math.isnan(object_distance(location)) and math.isnan(object_distance(location, "euclidean"))
    assert math.isnan(object_distance((0, 1.6, 150.0), max_distance=100.0))
    with pytest.raises(ValueError):
        object_distance((0, 0, 1.0), "depth")


def test_dataset_distances_and_collate(kitti_root):
    root, frames = kitti_root
    plain = DetectionDataset(root, SIZE)
    z = DetectionDataset(root, SIZE, distance="z", max_distance=100.0)
    assert "distances" not in plain[0] and collate_detection([plain[0]])["targets"].shape[1] == 6
    item = z[0]
    # The boxes are the same ones (same order) as without distances, and z is SynthRoad's.
    torch.testing.assert_close(item["boxes"], plain[0]["boxes"])
    np.testing.assert_allclose(np.sort(item["distances"].numpy()), np.sort(frames[0].distances), atol=0.006)
    assert item["camera"].tolist() == pytest.approx(list(frames[0].K[[0, 1, 0, 1], [0, 1, 2, 2]]), rel=1e-5)
    euclid = DetectionDataset(root, SIZE, distance="euclidean")[0]["distances"]
    assert (euclid >= item["distances"] - 1e-4).all() and (euclid > item["distances"]).any()
    # Frame 2's crafted labels: DontCare and Pedestrian dropped (class map); negative z, 0 and
    # beyond 100 m kept as boxes without a distance.
    bad = z[2]
    assert len(bad["boxes"]) == 4 and bad["distances"][0] == 4.0 and torch.isnan(bad["distances"][1:]).all()
    batch = collate_detection([z[0], bad])
    assert batch["targets"].shape == (len(item["boxes"]) + 4, 7)
    torch.testing.assert_close(batch["targets"][:, 6], torch.cat([item["distances"], bad["distances"]]),
                               equal_nan=True)
    assert batch["camera"].shape == (2, 4) and len(batch["distances"]) == 2
    with pytest.raises(ValueError):
        DetectionDataset(root, SIZE, distance="depth")


def test_flip_moves_principal_point(kitti_root):
    root, _ = kitti_root
    flipped = DetectionDataset(root, SIZE, distance="z", flip=True)
    plain = DetectionDataset(root, SIZE, distance="z")
    torch.manual_seed(0)
    cx = sorted({round(float(flipped[0]["camera"][2]), 3) for _ in range(8)})
    c = float(plain[0]["camera"][2])
    assert cx == pytest.approx(sorted([c, SIZE[1] - c]), abs=1e-3)


# --- the loss term, Eq. 3.35 --------------------------------------------------------------

def _outputs(model, batch=1, value=0.0):
    H, W = SIZE
    head = model.detect
    return [torch.full((batch, head.num_anchors, H // s, W // s, head.num_outputs), value, requires_grad=True)
            for s in head.strides]


def test_distance_term_hand_worked():
    model = models.create("yolov5n", num_classes=1, distance=True, width=0.125)
    assert model.detect.num_outputs == 5 + 1 + 1
    loss = YOLOLoss.for_model(model)
    targets = torch.tensor([[0.0, 0, 40, 20, 72, 44, 20.0]])
    outputs = _outputs(model)
    total, logs = loss(outputs, targets)
    levels = build_targets([o.shape[2:4] for o in outputs], targets[:, :6], model.detect.anchors, (8, 16, 32))
    used = sum(len(lv.image) > 0 for lv in levels)
    # Zero logits predict 50 m everywhere: ((50 - 20) / 100)^2 at every positive.
    assert logs["distance"] == pytest.approx(100 * 3 / 3 * used * 0.3 ** 2, rel=1e-5)
    no_distance, logs6 = loss(_outputs(model), targets[:, :6])
    assert logs6["distance"] == 0.0 and (total - no_distance).item() == pytest.approx(logs["distance"], rel=1e-5)
    for key in ("box", "obj", "cls"):
        assert logs6[key] == pytest.approx(logs[key])
    half, _ = YOLOLoss.for_model(model, YOLOLossConfig(distance=50.0))(_outputs(model), targets)
    assert (total - half).item() == pytest.approx(logs["distance"] / 2, rel=1e-5)
    # No usable distance (NaN, beyond range): no distance term, detection terms unchanged.
    for bad in (float("nan"), 150.0, -3.0):
        _, logs_bad = loss(_outputs(model), targets.clone().index_fill_(1, torch.tensor([6]), bad))
        assert logs_bad["distance"] == 0.0 and logs_bad["box"] == pytest.approx(logs["box"])


def test_plain_model_results_unchanged_and_bad_targets():
    plain = models.create("yolov5n", num_classes=1, width=0.125)
    loss = YOLOLoss.for_model(plain)
    targets = torch.tensor([[0.0, 0, 40, 20, 72, 44]])
    _, logs = loss(_outputs(plain), targets)
    assert set(logs) == {"box", "obj", "cls"}
    with pytest.raises(ValueError, match="distance"):
        loss(_outputs(plain), torch.cat([targets, torch.tensor([[20.0]])], 1))


def test_class_aware_term_weighted_by_class_probability():
    model = models.create("yolov5n", num_classes=2, distance=True, distance_per_class=True, width=0.125)
    assert model.detect.num_outputs == 5 + 2 + 2
    loss = YOLOLoss.for_model(model)
    targets = torch.tensor([[0.0, 1, 40, 20, 72, 44, 20.0]])
    outputs = _outputs(model)
    with torch.no_grad():
        for o in outputs:
            o[..., 5] = math.log(3.0)  # class 0 probability 0.75, class 1 0.5
    _, logs = loss(outputs, targets)
    levels = build_targets([o.shape[2:4] for o in outputs], targets[:, :6], model.detect.anchors, (8, 16, 32))
    used = sum(len(lv.image) > 0 for lv in levels)
    assert logs["distance"] == pytest.approx(100 * used * (0.75 + 0.5) * 0.3 ** 2, rel=1e-5)
    total, _ = loss(outputs, targets)
    total.backward()
    assert torch.isfinite(outputs[0].grad).all()


def _one_level_loss(distance_term, num_classes=1, per_class=False, neighbours=False):
    """One level of 4 x 4 cells at stride 8 with one 16 x 16 px anchor: a 16 x 16 box matches it
    (ratio 1 < anchor_t), so the assignment is known by hand."""
    cfg = YOLOLossConfig(balance=(1.0,), neighbours=neighbours, distance_term=distance_term)
    return YOLOLoss(torch.tensor([[[16.0, 16.0]]]), (8,), num_classes, cfg,
                    num_distance=num_classes if per_class else 1, max_distance=100.0)


def test_literal_distance_term_is_omega_times_sum_of_squared_metres():
    # Image 0: a box centred at (12, 20) px = cell (1.5, 2.5): its centre cell (gx 1, gy 2) only.
    # Image 1: centred at (10, 18) px = (1.25, 2.25) cells, with the neighbours on: the centre
    # cell (1, 2), its left (0, 2) and its top (1, 1) neighbour (both halves < 0.5, not cell 0).
    targets = torch.tensor([[0.0, 0, 4, 12, 20, 28, 20.0], [1.0, 0, 2, 10, 18, 26, 42.0]])
    logits = torch.linspace(-2, 2, 2 * 16).view(2, 1, 4, 4)  # a distinct distance logit per cell
    grid = torch.zeros(2, 1, 4, 4, 7)
    grid[..., 6] = logits
    grid.requires_grad_(True)
    assigned = {0: [(2, 1)], 1: [(2, 1), (2, 0), (1, 1)]}  # image -> (gy, gx)
    truth = {0: 20.0, 1: 42.0}
    expected = sum(100.0 * (100 * torch.sigmoid(logits[b, 0, gy, gx]).item() - truth[b]) ** 2
                   for b, cells in assigned.items() for gy, gx in cells)
    loss = _one_level_loss("metres", neighbours=True)
    levels = build_targets([(4, 4)], targets[:, :6], loss.anchors, loss.strides, neighbours=True)
    assert sorted(zip(levels[0].image.tolist(), levels[0].gy.tolist(), levels[0].gx.tolist())) == sorted(
        (b, gy, gx) for b, cells in assigned.items() for gy, gx in cells)
    total, logs = loss([grid], targets)
    without, logs6 = loss([grid], targets[:, :6])
    assert (total - without).item() == pytest.approx(expected, rel=1e-5)  # omega * sum, not times B = 2
    assert logs["distance"] * 2 == pytest.approx(expected, rel=1e-5)  # logged per image, as box/obj/cls
    for key in ("box", "obj", "cls"):
        assert logs[key] == pytest.approx(logs6[key])
    # Its gradient per logit: 2 omega (d' - d) d_max sigma (1 - sigma), on the assigned cells only.
    total.backward()
    grad = grid.grad[..., 6]
    for b, cells in assigned.items():
        for gy, gx in cells:
            s = torch.sigmoid(logits[b, 0, gy, gx]).item()
            assert grad[b, 0, gy, gx].item() == pytest.approx(2 * 100 * (100 * s - truth[b]) * 100 * s * (1 - s),
                                                              rel=1e-4)
    mask = torch.zeros_like(grad, dtype=torch.bool)
    for b, cells in assigned.items():
        for gy, gx in cells:
            mask[b, 0, gy, gx] = True
    assert (grad[~mask] == 0).all()
    # The normalised form on the same case: B * omega * mean((err / d_max)^2) with L = 1 level.
    normalised, _ = _one_level_loss("normalised", neighbours=True)([grid.detach()], targets)
    errors = [(100 * torch.sigmoid(logits[b, 0, gy, gx]).item() - truth[b]) / 100
              for b, cells in assigned.items() for gy, gx in cells]
    assert (normalised - without).item() == pytest.approx(2 * 100 * 3 * np.mean(np.square(errors)), rel=1e-5)


def test_literal_distance_term_class_aware_overflow_and_bad_config():
    # One box of class 1 at cell (1, 2), two classes, one distance per class: Eq. 3.35's
    # omega * sum_k C_ijk (d'_k - d)^2, C_ijk the class probabilities.
    targets = torch.tensor([[0.0, 1, 4, 12, 20, 28, 30.0]])
    grid = torch.zeros(1, 1, 4, 4, 9)
    grid[0, 0, 2, 1, 5:7] = torch.tensor([math.log(3.0), 0.0])  # C = 0.75, 0.5
    grid[0, 0, 2, 1, 7:9] = torch.tensor([0.0, math.log(3.0)])  # d' = 50 m, 75 m
    loss = _one_level_loss("metres", num_classes=2, per_class=True)
    total, _ = loss([grid], targets)
    without, _ = loss([grid], targets[:, :6])
    assert (total - without).item() == pytest.approx(100 * (0.75 * 20 ** 2 + 0.5 * 45 ** 2), rel=1e-5)
    # Float16 cannot hold the gradient bound omega * d_max^2 / 2 = 5e5: refused, not inf.
    with pytest.raises(ValueError, match="float32"):
        loss([grid.half()], targets)
    # The worst case stays finite in float32: every prediction at the far end of the range.
    worst = torch.zeros(1, 1, 4, 4, 9)
    worst[..., 7:] = 30.0
    worst.requires_grad_(True)
    far, _ = loss([worst], torch.tensor([[0.0, 1, 4, 12, 20, 28, 1e-3]]))
    far.backward()
    assert torch.isfinite(far) and torch.isfinite(worst.grad).all()
    with pytest.raises(ValueError, match="distance_term"):
        YOLOLossConfig(distance_term="feet")


# --- baselines and glue -------------------------------------------------------------------

def test_pinhole_baselines_invert_the_projection():
    camera = torch.tensor([240.0, 240.0, 200.0, 60.0])
    d = torch.tensor([5.0, 12.0, 40.0])
    h = 240.0 * 1.5 / d
    bottom = 60.0 + 240.0 * 1.65 / d
    boxes = torch.stack([torch.full_like(d, 100), bottom - h, torch.full_like(d, 120), bottom], 1)
    torch.testing.assert_close(geometry.pinhole_distance(boxes, camera, "height", height_prior=1.5), d)
    torch.testing.assert_close(geometry.pinhole_distance(boxes, camera, "ground", camera_height=1.65), d)
    above = torch.tensor([[100.0, 40, 120, 58]])  # bottom above the horizon: box height instead
    torch.testing.assert_close(geometry.pinhole_distance(above, camera, "ground", height_prior=1.5),
                               torch.tensor([240 * 1.5 / 18]))
    with pytest.raises(ValueError):
        geometry.pinhole_distance(boxes, camera, "lidar")


def test_fit_prior_predict_and_evaluate(kitti_root):
    root, _ = kitti_root
    data = torch.utils.data.Subset(DetectionDataset(root, SIZE, distance="z"), [0, 1])
    prior = geometry.fit_height_prior(data)
    assert 1.0 < prior < 3.5
    # A flipping set gives the same prior and leaves torch's RNG where it was.
    flipping = torch.utils.data.Subset(DetectionDataset(root, SIZE, distance="z", flip=True), [0, 1])
    state = torch.random.get_rng_state()
    assert geometry.fit_height_prior(flipping) == prior and torch.equal(state, torch.random.get_rng_state())
    torch.manual_seed(0)
    model = models.create("yolov5n", num_classes=1, distance=True, width=0.125)
    out = task.evaluate_distance(model, data, conf_threshold=0.001, height_prior=prior, batch_size=2)
    assert out.model["num_gt"] == sum(len(data[i]["boxes"]) for i in range(2))
    for p in out.predictions:
        assert set(p) >= {"boxes", "scores", "labels", "distances", "pinhole_height", "pinhole_ground"}
        assert ((p["distances"] >= 0) & (p["distances"] <= 100)).all()
    # The baselines are scored on exactly the model's matched pairs.
    for report in out.baselines.values():
        assert report["count"] == out.model["count"]
        np.testing.assert_array_equal(report["pairs"][:, 0], out.model["pairs"][:, 0])
    assert set(out.ranging) == {"learnt", "pinhole_height", "pinhole_ground"}
    n = sum(int(torch.isfinite(data[i]["distances"]).sum()) for i in range(2))
    assert all(r["count"] == n for r in out.ranging.values())
    rows = task.per_object_rows(out.predictions[0], out.targets[0])
    assert sum(r["true"] is not None for r in rows) == len(out.targets[0]["boxes"])


def test_distances_at_boxes_reads_the_label_column():
    torch.manual_seed(0)
    model = models.create("yolov5n", num_classes=2, distance=True, distance_per_class=True, width=0.125).eval()
    with torch.no_grad():
        for conv in model.detect.convs:
            w = conv.weight.view(model.detect.num_anchors, model.detect.num_outputs, -1)
            b = conv.bias.view(model.detect.num_anchors, model.detect.num_outputs)
            w[:, 7:] = 0.0
            b[:, 7], b[:, 8] = 0.0, math.log(3.0)  # class 0: 50 m, class 1: 75 m everywhere
    boxes = [torch.tensor([[10.0, 10, 50, 40], [100, 20, 140, 50]])]
    out = task.distances_at_boxes(model, torch.rand(1, 3, *SIZE), boxes, [torch.tensor([0, 1])])
    torch.testing.assert_close(out[0], torch.tensor([50.0, 75.0]))


def test_study_runs_train_as_the_old_ablation_config_did():
    # Field by field the TrainConfig the distance ablation built before thesislib.study
    # (TrainingBudget: warmup_steps 40, betas (0.937, 0.999), log_every steps // 10).
    import dataclasses

    from thesislib.engine import TrainConfig
    from thesislib.tasks.distance_study import DistanceStudy

    for steps, progress in ((400, False), (400, True), (1, False), (1000, False)):
        cfg = DistanceStudy(steps=steps)
        old = TrainConfig(max_steps=steps, batch_size=8, optimizer="adam", lr=3e-3, lr_schedule="cosine",
                          warmup_steps=40 if steps == 400 else round(0.1 * steps), final_lr_ratio=0.05,
                          betas=(0.937, 0.999), seed=3, progress=progress, log_every=max(steps // 10, 1))
        assert dataclasses.asdict(cfg.train_config(3, progress=progress)) == dataclasses.asdict(old)
    with pytest.raises(ValueError, match="variants"):
        DistanceStudy(variants=("-lidar",))


def _report(gain, term, rmse, map50, steps=400):
    import dataclasses

    from thesislib.tasks import distance_study

    config = dict(dataclasses.asdict(distance_study.DistanceStudy()), distance_gain=gain, distance_term=term, steps=steps,
                  variants=[""], seeds=[0, 1, 2])
    return dict(config=config, runs=[dict(variant="", seed=s, map50=m, count=10, ranging=dict(learnt=dict(rmse=r)))
                                     for s, (r, m) in enumerate(zip(rmse, map50))])


def test_compare_settings_pairs_seeds_and_checks_the_budget():
    from thesislib.tasks import distance_study

    reports = {"normalised": _report(100.0, "normalised", [10.0, 11.0, 12.0], [0.1, 0.2, 0.3]),
               "metres": _report(100.0, "metres", [13.0, 14.1, 14.9], [0.1, 0.25, 0.3])}
    rows = {r["label"]: r for r in distance_study.compare_settings(reports, "normalised")}
    assert rows["normalised"]["distance_term"] == "normalised" and rows["metres"]["distance_term"] == "metres"
    assert rows["metres"]["rmse"] == pytest.approx(14.0) and rows["metres"]["delta_rmse"] == pytest.approx(3.0)
    assert rows["metres"]["delta_rmse_std"] == pytest.approx(np.std([3.0, 3.1, 2.9], ddof=1))
    assert rows["metres"]["rmse_verdict"] == "larger than twice its spread"
    assert rows["metres"]["map50_verdict"] == "within twice its spread over seeds"  # +0, +0.05, +0
    assert distance_study.verdict(1.0, float("nan")) == "one seed"
    assert rows["metres"]["rmse_change"] == "is higher by more than twice its spread over seeds"
    assert rows["metres"]["map50_change"] == "moves by no more than twice its spread over seeds"
    assert distance_study.describe_change(-1.0, 0.1).startswith("is lower")
    assert rows["normalised"]["rmse_change"] == "the reference"
    with pytest.raises(ValueError, match="steps"):
        distance_study.compare_settings(dict(reports, short=_report(1.0, "normalised", [1, 2, 3], [0, 0, 0], steps=40)), "normalised")
    with pytest.raises(ValueError, match="reference"):
        distance_study.compare_settings(reports, "omega")


def test_thesis_tables_disagree_only_on_cbam_transformer():
    rows = {r["name"]: r for r in task.thesis_average_check()}
    assert [n for n, r in rows.items() if not r["agrees"]] == ["YOLOv7-CBAM-Transformer"]
    # Table 4.9 (3.701) is the mean of Table 5.6's three ranges; Table 5.6's Average says 3.872.
    assert rows["YOLOv7-CBAM-Transformer"]["bins_mean"] == rows["YOLOv7-CBAM-Transformer"]["table_4_9"] == 3.701
    assert rows["YOLOv7-CBAM-Transformer"]["average_5_6"] == 3.872
