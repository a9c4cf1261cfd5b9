"""Multi-vehicle tracking: detections per frame, one single-object tracker per track, and
Hungarian association (thesis §3.1.3, Fig. 3.7).

Each frame the thesis' loop

1. detects every vehicle (YOLOv5-CBAM-Transformer in the thesis; any callable here);
2. moves every track to its predicted box: the SiamRPN tracker's output when a tracker is
   given, else the last box shifted by the track's last velocity (association alone);
3. builds the cost matrix ``1 − IoU`` between predictions and detections, gates pairs below
   ``iou_threshold`` with a cost no assignment takes, and solves it with the Hungarian
   algorithm;
4. updates matched tracks with their detection, starts a track for every unmatched
   detection, and ends tracks that went ``max_age`` frames without a detection. An unmatched
   track keeps the Siamese prediction as its box while the tracker's score stays above
   ``keep_score`` — what SiamRPN adds over association alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from thesislib.metrics.tracking import box_iou_xywh
from thesislib.tracking.hungarian import hungarian

__all__ = ["MultiTracker", "Track"]

Detector = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
_GATED = 1e6  # larger than any sum of 1 - IoU costs, so a gated pair is never worth taking


@dataclass
class Track:
    """One vehicle's track: id, box ``x, y, w, h``, velocity of the box centre per frame,
    frames since its last detection, and its single-object tracker (or None)."""

    track_id: int
    box: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    misses: int = 0
    hits: int = 1
    tracker: object | None = None


class MultiTracker:
    """Detect, predict, associate, and manage track births and deaths.

    Args:
        detector: ``detector(image) -> (boxes [N, 4] x1, y1, x2, y2, scores [N])``.
        tracker_factory: ``tracker_factory() -> tracker`` with ``init(image, box_xywh)`` and
            ``track(image) -> (box_xywh, score)`` (a :class:`SiamRPNTracker`), or None for
            association alone with a constant-velocity prediction.
        iou_threshold: least IoU between a prediction and a detection for a match.
        max_age: frames a track survives without a detection.
        min_hits: detections a track needs before it is reported (1: report at once).
        score_threshold: detections below this score are ignored.
        keep_score: an unmatched track is reported at its Siamese prediction while the
            tracker's score is at least this.
    """

    def __init__(self, detector: Detector, tracker_factory: Callable[[], object] | None = None,
                 iou_threshold: float = 0.3, max_age: int = 3, min_hits: int = 1,
                 score_threshold: float = 0.3, keep_score: float = 0.9):
        if not 0 <= iou_threshold <= 1:
            raise ValueError(f"iou_threshold must lie in [0, 1], got {iou_threshold}")
        if max_age < 0 or min_hits < 1:
            raise ValueError(f"need max_age >= 0 and min_hits >= 1, got {max_age}, {min_hits}")
        self.detector, self.tracker_factory = detector, tracker_factory
        self.iou_threshold, self.max_age, self.min_hits = iou_threshold, max_age, min_hits
        self.score_threshold, self.keep_score = score_threshold, keep_score
        self.tracks: list[Track] = []
        self._next_id = 1

    def _predict(self, track: Track, image: np.ndarray) -> tuple[np.ndarray, float]:
        if track.tracker is not None:
            box, score = track.tracker.track(image)
            return np.asarray(box, dtype=np.float64), score
        return track.box + np.r_[track.velocity, 0, 0], 0.0

    def _start(self, image: np.ndarray, box: np.ndarray) -> None:
        tracker = None
        if self.tracker_factory is not None:
            tracker = self.tracker_factory()
            tracker.init(image, box)
        self.tracks.append(Track(self._next_id, box, tracker=tracker))
        self._next_id += 1

    def update(self, image: np.ndarray) -> np.ndarray:
        """Process one frame; returns the reported tracks ``[M, 5]``: id, x, y, w, h."""
        boxes, scores = self.detector(image)
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        keep = np.asarray(scores).reshape(-1) >= self.score_threshold
        detections = np.c_[boxes[keep, :2], boxes[keep, 2:] - boxes[keep, :2]]  # [N, 4] x, y, w, h
        predictions = [self._predict(t, image) for t in self.tracks]
        cost = np.ones((len(self.tracks), len(detections)))
        if predictions and len(detections):
            iou = box_iou_xywh(np.stack([p[0] for p in predictions]), detections)
            cost = np.where(iou >= self.iou_threshold, 1.0 - iou, _GATED)
        rows, cols = hungarian(cost) if cost.size else (np.zeros(0, int), np.zeros(0, int))
        matched = {(r, c) for r, c in zip(rows, cols) if cost[r, c] < _GATED}
        matched_tracks, matched_detections = {r for r, _ in matched}, {c for _, c in matched}
        reported = []
        for r, c in matched:
            track, box = self.tracks[r], detections[c]
            track.velocity = (box[:2] + box[2:] / 2) - (track.box[:2] + track.box[2:] / 2)
            track.box, track.misses, track.hits = box, 0, track.hits + 1
            if track.tracker is not None:
                track.tracker.init(image, box)  # re-anchor the template on the detection
        for r, track in enumerate(self.tracks):
            if r in matched_tracks:
                continue
            track.misses += 1
            box, score = predictions[r]
            if track.tracker is not None and score >= self.keep_score:
                track.box = box
                reported.append(track)
        self.tracks = [t for t in self.tracks if t.misses <= self.max_age]
        reported = [t for t in self.tracks if t.misses == 0 and t.hits >= self.min_hits] + \
                   [t for t in reported if t in self.tracks]
        for c in sorted(set(range(len(detections))) - matched_detections):
            self._start(image, detections[c])
            if self.min_hits == 1:
                reported.append(self.tracks[-1])
        return np.array([[t.track_id, *t.box] for t in reported]).reshape(-1, 5)

    def run(self, images) -> np.ndarray:
        """Track through ``images``; returns MOTChallenge rows ``frame (1-based), id, x, y, w, h``."""
        rows = []
        for frame, image in enumerate(images, start=1):
            rows += [[frame, *row] for row in self.update(image)]
        return np.array(rows).reshape(-1, 6)
