"""mAP against pycocotools (through torchmetrics), hand-worked cases and bad input."""
import numpy as np
import pytest
import torch

from thesislib.metrics import mean_average_precision


def _random_dataset(seed, n_images=12, n_classes=3):
    rng = np.random.default_rng(seed)
    preds, targets = [], []
    for i in range(n_images):
        n_gt = 0 if i % 5 == 0 else int(rng.integers(1, 6))  # some images without targets
        xy = rng.uniform(0, 200, (n_gt, 2))
        gt = np.concatenate([xy, xy + rng.uniform(10, 60, (n_gt, 2))], 1)
        gl = rng.integers(0, n_classes, n_gt)
        if i % 7 == 3:  # some images without predictions
            pb, ps, pl = np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)
        else:
            jitter = gt + rng.normal(0, 4, gt.shape)
            jitter[:, 2:] = np.maximum(jitter[:, 2:], jitter[:, :2] + 1)
            n_fp = int(rng.integers(0, 4))
            fxy = rng.uniform(0, 200, (n_fp, 2))
            fp = np.concatenate([fxy, fxy + rng.uniform(5, 50, (n_fp, 2))], 1)
            pb = np.concatenate([jitter, fp])
            pl = np.concatenate([np.where(rng.random(n_gt) < 0.85, gl, rng.integers(0, n_classes, n_gt)),
                                 rng.integers(0, n_classes, n_fp)])
            ps = rng.random(len(pb))
        preds.append(dict(boxes=torch.tensor(pb, dtype=torch.float32), scores=torch.tensor(ps, dtype=torch.float32),
                          labels=torch.tensor(pl, dtype=torch.long)))
        targets.append(dict(boxes=torch.tensor(gt, dtype=torch.float32), labels=torch.tensor(gl, dtype=torch.long)))
    return preds, targets


def _cocoeval(preds, targets):
    """(mAP@0.5:0.95, mAP@0.5) from pycocotools' COCOeval itself."""
    import contextlib
    import io

    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    images, annotations, detections = [], [], []
    xywh = lambda b: [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]  # noqa: E731
    for i, (p, t) in enumerate(zip(preds, targets)):
        images.append(dict(id=i))
        for box, label in zip(t["boxes"].tolist(), t["labels"].tolist()):
            annotations.append(dict(id=len(annotations) + 1, image_id=i, category_id=label, bbox=xywh(box),
                                    area=(box[2] - box[0]) * (box[3] - box[1]), iscrowd=0))
        for box, label, score in zip(p["boxes"].tolist(), p["labels"].tolist(), p["scores"].tolist()):
            detections.append(dict(image_id=i, category_id=label, bbox=xywh(box), score=score))
    labels = {a["category_id"] for a in annotations} | {d["category_id"] for d in detections}
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = dict(images=images, annotations=annotations, categories=[dict(id=c) for c in labels])
        gt.createIndex()
        evaluator = COCOeval(gt, gt.loadRes(detections), "bbox")
        evaluator.evaluate()
        evaluator.accumulate()
        evaluator.summarize()
    return evaluator.stats[0], evaluator.stats[1]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_agrees_with_pycocotools(seed):
    pytest.importorskip("pycocotools")
    preds, targets = _random_dataset(seed)
    expected_map, expected_map50 = _cocoeval(preds, targets)
    ours = mean_average_precision(preds, targets)
    assert ours["map50"] == pytest.approx(expected_map50, abs=1e-3)
    assert ours["map50_95"] == pytest.approx(expected_map, abs=1e-3)
    assert 0.0 < ours["map50_95"] < ours["map50"] < 1.0  # a non-trivial case


@pytest.mark.parametrize("seed", [0, 1])
def test_agrees_with_torchmetrics(seed):
    # torchmetrics builds its recall points with float32 torch.linspace (0.7 becomes
    # 0.69999999), which differs from COCOeval's float64 grid where a recall lands exactly
    # on a point; so pass COCOeval's own grid.
    tm = pytest.importorskip("torchmetrics.detection")
    preds, targets = _random_dataset(seed)
    ref = tm.MeanAveragePrecision(iou_type="bbox", backend="pycocotools",
                                  rec_thresholds=np.linspace(0, 1, 101).tolist())
    ref.update(preds, targets)
    expected = ref.compute()
    ours = mean_average_precision(preds, targets)
    assert ours["map50"] == pytest.approx(float(expected["map_50"]), abs=1e-3)
    assert ours["map50_95"] == pytest.approx(float(expected["map"]), abs=1e-3)


def test_hand_worked():
    # Two ground truths; detections: a hit (0.9), a miss (0.8), the second hit (0.7).
    # Precision at recall 0.5 is 1, at recall 1 it is 2/3: AP = (51 * 1 + 50 * 2/3) / 101.
    gt = dict(boxes=torch.tensor([[0., 0, 10, 10], [20, 20, 30, 30]]), labels=torch.tensor([0, 0]))
    pred = dict(boxes=torch.tensor([[0., 0, 10, 10], [50, 50, 60, 60], [20, 20, 30, 30]]),
                scores=torch.tensor([0.9, 0.8, 0.7]), labels=torch.tensor([0, 0, 0]))
    out = mean_average_precision([pred], [gt])
    assert out["map50"] == pytest.approx((51 + 50 * 2 / 3) / 101)
    assert out["map50_95"] == pytest.approx(out["map50"])  # exact boxes: every threshold alike
    assert out["recall"] == pytest.approx(1.0) and out["precision"] == pytest.approx(2 / 3)


def test_perfect_and_empty():
    gt = dict(boxes=torch.tensor([[0., 0, 10, 10]]), labels=torch.tensor([0]))
    perfect = dict(boxes=gt["boxes"], scores=torch.tensor([0.5]), labels=torch.tensor([0]))
    none = dict(boxes=torch.zeros(0, 4), scores=torch.zeros(0), labels=torch.zeros(0, dtype=torch.long))
    assert mean_average_precision([perfect], [gt])["map50_95"] == pytest.approx(1.0)
    assert mean_average_precision([none], [gt])["map50"] == 0.0
    empty_gt = dict(boxes=torch.zeros(0, 4), labels=torch.zeros(0, dtype=torch.long))
    assert np.isnan(mean_average_precision([perfect], [empty_gt])["map50"])


def test_bad_input_raises():
    gt = dict(boxes=torch.tensor([[0., 0, 10, 10]]), labels=torch.tensor([0]))
    flipped = dict(boxes=torch.tensor([[10., 0, 0, 10]]), scores=torch.tensor([0.5]), labels=torch.tensor([0]))
    nan = dict(boxes=torch.tensor([[0., 0, 10, 10]]), scores=torch.tensor([float("nan")]), labels=torch.tensor([0]))
    for bad in (flipped, nan):
        with pytest.raises(ValueError):
            mean_average_precision([bad], [gt])
    with pytest.raises(ValueError):
        mean_average_precision([], [gt])
