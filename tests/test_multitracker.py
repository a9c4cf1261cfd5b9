"""``MultiTracker``'s association loop on SynthRoad drives with detections made from the
ground truth, scored by ``clear_mot``."""
import numpy as np
import pytest

from thesislib.data import SynthRoad
from thesislib.metrics import clear_mot
from thesislib.tracking.multi import MultiTracker


class GroundTruthDetector:
    """Detections from the frames' ground truth, optionally with dropouts and jitter."""

    def __init__(self, frames, drop=0.0, jitter=0.0, seed=0):
        self.frames, self.drop, self.jitter = frames, drop, jitter
        self.rng = np.random.default_rng(seed)
        self.t = 0

    def __call__(self, image):
        frame = self.frames[self.t]
        self.t += 1
        keep = self.rng.random(len(frame)) >= self.drop
        boxes = frame.boxes[keep] + self.rng.normal(0, self.jitter, (keep.sum(), 4))
        return boxes, np.ones(keep.sum())


def _ground_truth(frames):
    return np.array([[f_i + 1, t, b[0], b[1], b[2] - b[0], b[3] - b[1]]
                     for f_i, f in enumerate(frames) for t, b in zip(f.track_ids, f.boxes)])


@pytest.fixture(scope="module")
def drive():
    return SynthRoad(seed=4, size=(128, 416)).sequence(40)


def test_perfect_detections_give_near_perfect_tracks(drive):
    tracker = MultiTracker(GroundTruthDetector(drive), iou_threshold=0.3)
    result = clear_mot(_ground_truth(drive), tracker.run([f.image for f in drive]))
    # every box is reported; the only errors are identity switches of oncoming vehicles
    # leaving the image, whose boxes jump by more than their overlap at 10 Hz
    assert result["FP"] == result["FN"] == 0
    assert result["IDSW"] <= 0.02 * result["num_objects"] and result["MOTA"] > 0.97


def test_dropouts_are_bridged_by_max_age(drive):
    def run(max_age):
        tracker = MultiTracker(GroundTruthDetector(drive, drop=0.15, jitter=0.5, seed=1), max_age=max_age)
        return clear_mot(_ground_truth(drive), tracker.run([f.image for f in drive]))
    forgetful, patient = run(0), run(3)
    assert patient["IDSW"] < forgetful["IDSW"] or patient["IDF1"] > forgetful["IDF1"]
    assert patient["FP"] == 0  # association alone reports only detected boxes
    assert patient["MOTA"] > 0.75


def test_bad_arguments():
    with pytest.raises(ValueError, match="iou_threshold"):
        MultiTracker(lambda image: (np.zeros((0, 4)), np.zeros(0)), iou_threshold=1.5)
    with pytest.raises(ValueError, match="max_age"):
        MultiTracker(lambda image: (np.zeros((0, 4)), np.zeros(0)), max_age=-1)
    empty = MultiTracker(lambda image: (np.zeros((0, 4)), np.zeros(0)))
    assert empty.run([np.zeros((8, 8, 3), np.uint8)] * 3).shape == (0, 6)
