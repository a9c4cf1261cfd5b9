"""Exporters -> readers: SynthRoad frames written in the real formats come back unchanged."""
import numpy as np
import pytest

from thesislib.data.camvid import CamVidDataset
from thesislib.data.export import (OCCLUSION_THRESHOLDS, export_camvid, export_kitti,
                                   export_kitti_tracking, export_mot, occlusion_level,
                                   truncation_level)
from thesislib.data.frame import SEMANTIC_CLASSES, VEHICLE_TYPES, Frame
from thesislib.data.kitti import KittiObjectDataset, KittiTrackingDataset, read_image
from thesislib.data.mot import FRAME, H, ID, W, X, Y, read_mot, read_seqinfo
from thesislib.data.scene import SKY_DEPTH
from thesislib.data.synthetic import SynthRoad

SKY, ROAD, VEHICLE = (SEMANTIC_CLASSES.index(c) for c in ("sky", "road", "vehicle"))
LABEL_TOL = 0.005 + 1e-6  # 2 decimals in label_2
DEPTH_TOL = 1 / 512 + 1e-6  # 16-bit PNG quantisation


def make_frame(index: int, height: int = 30, width: int = 50, n: int = 3) -> Frame:
    """A hand-filled Frame: sky on top, road below, ``n`` vehicles with known values."""
    rng = np.random.default_rng(index)
    semantic = np.full((height, width), ROAD, np.uint8)
    semantic[: height // 3] = SKY
    semantic[height // 3, :5] = 255
    depth = rng.uniform(2.0, 80.0, (height, width)).astype(np.float32)
    depth[semantic == SKY] = SKY_DEPTH
    x1 = rng.uniform(0, width - 12, n)
    y1 = rng.uniform(height / 3, height - 8, n)
    boxes = np.column_stack([x1, y1, x1 + rng.uniform(3, 10, n), y1 + rng.uniform(2, 7, n)])
    for x_lo, y_lo, x_hi, y_hi in boxes.astype(int):
        semantic[y_lo:y_hi, x_lo:x_hi] = VEHICLE
    K = np.array([[40.0, 0, width / 2 - 0.5], [0, 40.0, height / 3], [0, 0, 1]])
    return Frame(
        index=index, image=rng.integers(0, 256, (height, width, 3), dtype=np.uint8),
        semantic=semantic, depth=depth, boxes=boxes.astype(np.float32),
        labels=np.arange(n) % len(VEHICLE_TYPES), track_ids=np.arange(n) + 10,
        distances=rng.uniform(5, 60, n).astype(np.float32),
        occlusion=np.array([0.0, 0.3, 0.7, 0.04, 0.5][:n], np.float32),
        truncation=np.array([0.0, 0.25, 0.0005, 0.9, 0.0][:n], np.float32),
        dimensions=rng.uniform(1.4, 4.5, (n, 3)).astype(np.float32),
        locations=rng.uniform(-8, 8, (n, 3)).astype(np.float32),
        rotation_y=rng.uniform(-3, 3, n).astype(np.float32),
        alpha=rng.uniform(-3, 3, n).astype(np.float32), K=K, camera_height=1.65)


class FakeSynth:
    """The two methods the exporters use, over hand-filled Frames."""

    def frame(self, i):
        return make_frame(i)

    def sequence(self, n_frames, start=0):
        return [make_frame(t) for t in range(start, start + n_frames)]


def _check_objects(objects, frame, tracking=False):
    assert [o.type for o in objects] == [VEHICLE_TYPES[k] for k in frame.labels]
    np.testing.assert_allclose([o.bbox for o in objects], frame.boxes, atol=LABEL_TOL)
    np.testing.assert_allclose([o.location for o in objects], frame.locations, atol=LABEL_TOL)
    np.testing.assert_allclose([o.location[2] for o in objects], frame.locations[:, 2],
                               atol=LABEL_TOL)
    np.testing.assert_allclose([o.dimensions for o in objects], frame.dimensions, atol=LABEL_TOL)
    np.testing.assert_allclose([o.rotation_y for o in objects], frame.rotation_y, atol=LABEL_TOL)
    np.testing.assert_allclose([o.alpha for o in objects], frame.alpha, atol=LABEL_TOL)
    assert [o.occluded for o in objects] == [occlusion_level(f) for f in frame.occlusion]
    if tracking:
        assert [o.track_id for o in objects] == frame.track_ids.tolist()
        assert [o.truncated for o in objects] == [truncation_level(f) for f in frame.truncation]
    else:
        np.testing.assert_allclose([o.truncated for o in objects], frame.truncation, atol=LABEL_TOL)


def _check_kitti_sample(sample, frame):
    np.testing.assert_array_equal(sample.image, frame.image)
    _check_objects(sample.objects, frame)
    # sky (SKY_DEPTH) and depths beyond the PNG's 65535/256 m are not measurements: 0
    measured = (frame.semantic != SKY) & (frame.depth < 65535 / 256)
    assert np.all(sample.depth[~measured] == 0) and measured.mean() > 0.3
    assert np.abs(sample.depth[measured] - frame.depth[measured]).max() <= DEPTH_TOL
    np.testing.assert_array_equal(sample.semantic, frame.semantic)
    np.testing.assert_allclose(sample.calib["P2"], frame.P2, rtol=1e-11)
    np.testing.assert_array_equal(sample.calib["R0_rect"], np.eye(3))


def test_levels_follow_the_documented_thresholds():
    assert OCCLUSION_THRESHOLDS == (0.05, 0.5)
    assert [occlusion_level(f) for f in (0, 0.049, 0.05, 0.3, 0.5, 1.0)] == [0, 0, 1, 1, 2, 2]
    assert [truncation_level(f) for f in (0, 0.0009, 0.002, 0.99, 1.0)] == [0, 0, 1, 1, 2]


def test_export_kitti_hand_built_frames(tmp_path):
    root = export_kitti(FakeSynth(), tmp_path, n=2, start=5)
    dataset = KittiObjectDataset(root)
    assert dataset.frame_ids == ["000005", "000006"]
    for sample in dataset:
        _check_kitti_sample(sample, make_frame(int(sample.frame_id)))
    assert [o.occluded for o in dataset[0].objects] == [0, 1, 2]


def test_export_kitti_tracking_hand_built_frames(tmp_path):
    root = export_kitti_tracking(FakeSynth(), tmp_path, n_frames=3, sequence_id=7)
    dataset = KittiTrackingDataset(root, sequence=7)
    assert dataset.frames == [0, 1, 2]
    assert "R_rect " in (root / "training" / "calib" / "0007.txt").read_text()
    for t, sample in enumerate(dataset):
        frame = make_frame(t)
        np.testing.assert_array_equal(sample.image, frame.image)
        _check_objects(sample.objects, frame, tracking=True)
    np.testing.assert_allclose(dataset.calib["Tr_velo_to_cam"][:, :3] @ [1, 0, 0], [0, 0, 1])


def test_export_mot_hand_built_frames(tmp_path):
    root = export_mot(FakeSynth(), tmp_path, n_frames=3, name="Fake-01")
    gt = read_mot(root / "Fake-01" / "gt" / "gt.txt")
    assert sorted(set(gt[:, FRAME])) == [1, 2, 3]
    for t in range(3):
        frame, rows = make_frame(t), gt[gt[:, FRAME] == t + 1]
        order = np.argsort(frame.track_ids)
        np.testing.assert_array_equal(rows[:, ID], frame.track_ids[order])
        boxes = frame.boxes[order].astype(np.float64)
        np.testing.assert_allclose(rows[:, [X, Y]], boxes[:, :2], atol=1e-6)
        np.testing.assert_allclose(rows[:, [W, H]], boxes[:, 2:] - boxes[:, :2], atol=1e-6)
    info = read_seqinfo(root / "Fake-01" / "seqinfo.ini")
    assert (info["seqLength"], info["imWidth"], info["imHeight"]) == ("3", "50", "30")
    assert read_image(root / "Fake-01" / "img1" / "000003.jpg").shape == (30, 50, 3)


def test_export_camvid_hand_built_frames(tmp_path):
    root = export_camvid(FakeSynth(), tmp_path, n=2, split="val")
    dataset = CamVidDataset(root, "val")
    assert dataset.names == ["000000", "000001"]
    for i, sample in enumerate(dataset):
        np.testing.assert_array_equal(sample.label, make_frame(i).semantic)
        np.testing.assert_array_equal(sample.image, make_frame(i).image)


def test_sequence_with_changing_camera_is_refused(tmp_path):
    class Zoom(FakeSynth):
        def sequence(self, n_frames, start=0):
            frames = super().sequence(n_frames, start)
            frames[1].K = frames[1].K * 2
            return frames
    with pytest.raises(ValueError, match="one calibration"):
        export_kitti_tracking(Zoom(), tmp_path, n_frames=2)


# --- real SynthRoad frames ------------------------------------------------------------

@pytest.fixture(scope="module")
def synth():
    return SynthRoad(seed=3, size=(64, 208))


def test_synthroad_kitti_round_trip(tmp_path, synth):
    synth.export_kitti(tmp_path, n=2)
    dataset = KittiObjectDataset(tmp_path)
    assert len(dataset) == 2
    for i, sample in enumerate(dataset):
        frame = synth.frame(i)
        _check_kitti_sample(sample, frame)
        np.testing.assert_allclose([o.location[2] for o in sample.objects], frame.distances,
                                   atol=LABEL_TOL)


def test_synthroad_tracking_and_mot_round_trip(tmp_path, synth):
    frames = synth.sequence(4)
    synth.export_kitti_tracking(tmp_path / "kitti", 4, sequence_id=1)
    dataset = KittiTrackingDataset(tmp_path / "kitti", 1)
    assert len(dataset) == 4
    for sample, frame in zip(dataset, frames):
        np.testing.assert_array_equal(sample.image, frame.image)
        _check_objects(sample.objects, frame, tracking=True)
    synth.export_mot(tmp_path / "mot", 4)
    gt = read_mot(tmp_path / "mot" / "SynthRoad-01" / "gt" / "gt.txt")
    assert len(gt) == sum(len(f) for f in frames)
    ids = {o.track_id for o in dataset.objects}
    assert set(gt[:, ID].astype(int)) == ids


def test_synthroad_camvid_round_trip(tmp_path, synth):
    synth.export_camvid(tmp_path, n=2)
    dataset = CamVidDataset(tmp_path, "train")
    for i, sample in enumerate(dataset):
        np.testing.assert_array_equal(sample.label, synth.frame(i).semantic)
