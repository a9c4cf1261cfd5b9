"""Detection data (KITTI and YOLO folders, letterbox, difficulty filter, bad labels), and the
``detect study`` writing a resumable results file with today's training settings."""
import numpy as np
import pytest
import torch

from thesislib import study
from thesislib.cli import main
from thesislib.data import SynthRoad
from thesislib.data.detection import DetectionDataset, collate_detection, letterbox
from thesislib.data.image_io import write_image
from thesislib.engine import TrainConfig
from thesislib.tasks.detection_study import DetectionStudy, summary_rows


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("det")
    SynthRoad(seed=3, size=(64, 192)).export_kitti(root, 4)
    return root


def test_kitti_dataset_and_collate(kitti_root):
    plain = DetectionDataset(kitti_root, (64, 192))
    assert len(plain) == 4
    item = plain[0]
    assert item["image"].shape == (3, 64, 192) and 0 <= item["image"].min() and item["image"].max() <= 1
    assert (item["boxes"][:, 2:] > item["boxes"][:, :2]).all()
    assert (item["boxes"][:, [0, 2]] <= 192).all() and (item["boxes"][:, [1, 3]] <= 64).all()
    strict = DetectionDataset(kitti_root, (64, 192), min_height=10)
    for i in range(4):
        h = strict[i]["boxes"][:, 3] - strict[i]["boxes"][:, 1]
        assert (h >= 10 - 0.01).all() and len(h) <= len(plain[i]["boxes"])
    batch = collate_detection([plain[i] for i in range(4)])
    assert batch["image"].shape == (4, 3, 64, 192)
    assert batch["targets"].shape == (sum(len(plain[i]["boxes"]) for i in range(4)), 6)
    assert batch["targets"][:, 0].tolist() == sorted(batch["targets"][:, 0].tolist())


def test_flip_mirrors_boxes(kitti_root):
    plain, flipped = DetectionDataset(kitti_root, (64, 192)), DetectionDataset(kitti_root, (64, 192), flip=True)
    torch.manual_seed(0)
    seen = False
    for _ in range(6):
        a, b = plain[1], flipped[1]
        if not torch.equal(a["image"], b["image"]):
            seen = True
            torch.testing.assert_close(b["image"], a["image"].flip(-1))
            torch.testing.assert_close(b["boxes"][:, [2, 0]], 192 - a["boxes"][:, [0, 2]])
    assert seen


def test_cache_gives_the_same_items_and_survives_flips(kitti_root):
    plain = DetectionDataset(kitti_root, (64, 192), distance="z")
    cached = DetectionDataset(kitti_root, (64, 192), distance="z", flip=True, cache=True)
    torch.manual_seed(0)
    for _ in range(3):  # reads from the cache after the first pass, flipped or not
        for i in range(len(plain)):
            a, b = plain[i], cached[i]
            if not torch.equal(a["image"], b["image"]):  # flipped: undo it
                mirrored = b["boxes"][:, [2, 1, 0, 3]] * torch.tensor([-1, 1, -1, 1]) + torch.tensor([192, 0, 192, 0])
                b = dict(b, image=b["image"].flip(-1), boxes=mirrored)
            torch.testing.assert_close(b["image"], a["image"])
            torch.testing.assert_close(b["boxes"], a["boxes"])
            torch.testing.assert_close(b["distances"], a["distances"], equal_nan=True)
    assert len(cached._cache) == len(plain)


def test_letterbox_scales_boxes_and_pads():
    image = np.zeros((100, 300, 3), np.uint8)
    out, boxes, scale = letterbox(image, np.array([[30.0, 10, 60, 40]]), (64, 192))
    assert out.shape == (64, 192, 3) and scale == pytest.approx(0.64)
    np.testing.assert_allclose(boxes, [[19.2, 6.4, 38.4, 25.6]], rtol=1e-5)
    assert (out[64 - 0:, :] == 114).all() and out[:64, :192].max() <= 114


def test_yolo_folder_and_bad_labels(tmp_path):
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    write_image(tmp_path / "images" / "a.png", np.zeros((64, 64, 3), np.uint8))
    (tmp_path / "labels" / "a.txt").write_text("0 0.5 0.5 0.25 0.5\n")
    item = DetectionDataset(tmp_path, (64, 64))[0]
    torch.testing.assert_close(item["boxes"], torch.tensor([[24.0, 16.0, 40.0, 48.0]]))
    (tmp_path / "labels" / "a.txt").write_text("0 0.5 0.5 -0.25 0.5\n")  # negative width: x2 < x1
    with pytest.raises(ValueError, match="x2 < x1"):
        DetectionDataset(tmp_path, (64, 64))[0]
    with pytest.raises(ValueError, match="multiples of 32"):
        DetectionDataset(tmp_path, (64, 70))


def test_study_runs_are_todays_train_configs():
    # the TrainConfig each run of results/detection_ablation.json was trained with (before
    # the study pipeline), field by field: 40 warm-up steps of 400, beta1 0.937, log every 40
    cfg = DetectionStudy()
    for seed in cfg.seeds:
        assert cfg.train_config(seed) == TrainConfig(
            max_steps=400, batch_size=8, optimizer="adam", lr=3e-3, lr_schedule="cosine", warmup_steps=40,
            final_lr_ratio=0.05, betas=(0.937, 0.999), seed=seed, progress=False, log_every=40)


def test_detect_study_writes_a_study_file_and_resumes(tmp_path):
    out = tmp_path / "study.json"
    argv = ["detect", "study", "--out", str(out), "variants=['', '-cbam-tr']", "seeds=[0]", "steps=1",
            "batch_size=2", "train_frames=2", "val_frames=2", "image_size=[64, 192]", "fps_iterations=1"]
    assert main(argv) == 0
    report = study.load(out, study="detection")
    assert [r["name"] for r in report["runs"]] == ["yolov5n", "yolov5n-cbam-tr"]
    assert report["command"].startswith("python") and report["config"]["image_size"] == [64, 192]
    assert report["provenance"]["torch"] == torch.__version__ and all(r["code"] for r in report["runs"])
    assert all(0 <= r["map50"] <= 1 for r in report["runs"] if r["map50"] is not None)
    rows = summary_rows(report)
    assert rows[0]["delta_map50"] == 0 and np.isnan(rows[1]["map50_std"])  # one seed: no spread
    # started again with the same settings, it keeps the finished runs instead of redoing them
    assert main(argv) == 0
    assert [r["train_seconds"] for r in study.load(out)["runs"]] == [r["train_seconds"] for r in report["runs"]]
