"""MOTChallenge files: the bundled TUD samples, round trips, KITTI conversion, bad input."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from thesislib.data.kitti import KittiObject, read_tracking_labels
from thesislib.data.mot import (CONF, FRAME, H, ID, W, X, X3D, Y, Z3D, frames_to_mot, kitti_to_mot,
                                kitti_tracking_to_mot, read_mot, read_seqinfo, write_mot, write_seqinfo)
from thesislib.data.paths import SAMPLES_DIR, sample_path

MOT = SAMPLES_DIR / "mot_motmetrics"


@pytest.mark.parametrize("sequence, rows, frames, ids, first", [
    ("TUD-Campus", 359, 71, 8, "1,1,399,182,121,229,1,-1,-1,-1"),
    ("TUD-Stadtmitte", 1156, 179, 10, "1,1,88,99,61.08,218.56,1,4.4852,5.5016,0")])
def test_tud_ground_truth(sequence, rows, frames, ids, first):
    gt = read_mot(MOT / sequence / "gt.txt")
    assert gt.shape == (rows, 10) and gt.dtype == np.float64
    assert len(np.unique(gt[:, FRAME])) == frames and len(np.unique(gt[:, ID])) == ids
    order = np.lexsort((gt[:, ID], gt[:, FRAME]))
    np.testing.assert_array_equal(order, np.arange(len(gt)))  # sorted by frame, then id
    assert (MOT / sequence / "gt.txt").read_text().splitlines()[0] == first
    np.testing.assert_array_equal(gt[0], [float(v) for v in first.split(",")])


def test_results_file_and_expected_metrics_are_bundled():
    assert read_mot(MOT / "TUD-Campus" / "test.txt").shape == (222, 10)
    expected = json.loads(sample_path("mot_motmetrics", "expected_metrics.json").read_text())
    assert expected["TUD-Campus"][expected["columns"].index("mota")] == 0.526462


def test_short_rows_are_filled_with_minus_one(tmp_path):
    (tmp_path / "det.txt").write_text("3, 7, 10.5, 20, 30, 40\n1,2,1,2,3,4,0.9,5\n")
    rows = read_mot(tmp_path / "det.txt")
    np.testing.assert_array_equal(rows[0], [1, 2, 1, 2, 3, 4, 0.9, 5, -1, -1])
    np.testing.assert_array_equal(rows[1], [3, 7, 10.5, 20, 30, 40, -1, -1, -1, -1])


def test_round_trip(tmp_path):
    gt = read_mot(MOT / "TUD-Stadtmitte" / "gt.txt")
    np.testing.assert_array_equal(read_mot(write_mot(tmp_path / "gt.txt", gt)), gt)
    rng = np.random.default_rng(0)
    rows = np.column_stack([np.arange(1, 21), rng.integers(0, 5, 20), rng.uniform(-5, 900, (20, 4)),
                            rng.random(20)])
    back = read_mot(write_mot(tmp_path / "res.txt", rows))
    np.testing.assert_allclose(back[:, :7], rows[np.lexsort((rows[:, 1], rows[:, 0]))], atol=5e-7)
    np.testing.assert_array_equal(back[:, X3D:], -1)
    first = (tmp_path / "gt.txt").read_text().splitlines()[0]
    assert first == "1,1,88,99,61.08,218.56,1,4.4852,5.5016,0"


def test_kitti_tracking_to_mot_on_sequence_0001():
    objects = read_tracking_labels(SAMPLES_DIR / "kitti_tracking" / "training" / "label_02"
                                   / "0001.txt")
    rows = kitti_tracking_to_mot(objects)
    assert rows.shape == (2821, 10) and len(np.unique(rows[:, ID])) == 92
    assert rows[:, FRAME].min() == 1 and np.all(rows[:, CONF] == 1)
    everything = kitti_tracking_to_mot(objects, types=None)
    assert len(everything) == sum(o.type != "DontCare" for o in objects)


def test_kitti_box_becomes_top_left_width_height():
    car = KittiObject("Car", 0, 0, 0.0, (10.0, 20.0, 50.0, 80.0), (1.5, 1.6, 4.0), (0, 1.6, 20),
                      0.0, frame=4, track_id=3)
    rows = kitti_tracking_to_mot([car, KittiObject("DontCare", -1, -1, -10, (0, 0, 1, 1),
                                                   (-1, -1, -1), (-1000,) * 3, -10, frame=4,
                                                   track_id=-1)], frame_offset=0)
    np.testing.assert_array_equal(rows[:, [FRAME, ID, X, Y, W, H, Z3D]],
                                  [[4, 3, 10, 20, 40, 60, -1]])


def test_kitti_to_mot_splits_evaluated_and_ignored_as_the_devkit():
    objects = read_tracking_labels(SAMPLES_DIR / "kitti_tracking" / "training" / "label_02" / "0001.txt")
    gt, ignored = kitti_to_mot(objects, min_height=25)
    vehicles = kitti_tracking_to_mot(objects)[:, :6]  # every car and van, sorted
    assert len(gt) + len(ignored) == len(vehicles) + sum(o.type == "DontCare" for o in objects)
    assert np.all(gt[:, H] >= 25) and np.array_equal(gt, gt[np.lexsort((gt[:, ID], gt[:, FRAME]))])
    evaluated = {tuple(r) for r in gt}
    assert evaluated <= {tuple(r) for r in vehicles}
    every, none_ignored = kitti_to_mot(objects, min_height=0, max_occlusion=3, max_truncation=2)
    np.testing.assert_array_equal(every, vehicles)
    assert len(none_ignored) == sum(o.type == "DontCare" for o in objects)


def test_frames_to_mot_rows_and_filter():
    frame = SimpleNamespace(track_ids=np.array([4, 9]), boxes=np.array([[10.0, 20, 50, 80], [0, 0, 5, 5]]),
                            occlusion=np.array([0.0, 0.0]), truncation=np.array([0.0, 0.6]))
    gt, ignored = frames_to_mot([frame, frame], min_height=10, max_truncation=0.5)
    np.testing.assert_array_equal(gt, [[1, 4, 10, 20, 40, 60], [2, 4, 10, 20, 40, 60]])
    np.testing.assert_array_equal(ignored[:, :2], [[1, 9], [2, 9]])


def test_seqinfo_round_trip(tmp_path):
    write_seqinfo(tmp_path / "seqinfo.ini", "Seq", seq_length=5, width=640, height=192)
    assert read_seqinfo(tmp_path / "seqinfo.ini") == {
        "name": "Seq", "imDir": "img1", "frameRate": "10", "seqLength": "5", "imWidth": "640",
        "imHeight": "192", "imExt": ".jpg"}


def test_malformed_lines_name_file_and_line(tmp_path):
    path = tmp_path / "gt.txt"
    path.write_text("1,1,399,182,121,229,1,-1,-1,-1\n1,2,282,201,92\n")
    with pytest.raises(ValueError, match=r"gt\.txt, line 2: expected 6 to 10"):
        read_mot(path)
    path.write_text("1,1,399,182,121,229\n\n1,2,282,abc,92,184\n")
    with pytest.raises(ValueError, match=r"gt\.txt, line 3: every column must be a number"):
        read_mot(path)
    with pytest.raises(ValueError, match="integers"):
        write_mot(tmp_path / "bad.txt", [[1.5, 1, 0, 0, 1, 1]])
