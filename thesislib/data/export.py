"""Write SynthRoad frames in the real datasets' formats (DESIGN.md, "Data", item 2).

Each exporter takes the ``SynthRoad`` object first (anything with ``frame(i)`` and
``sequence(n_frames)`` returning ``Frame`` objects) and writes the files a real dataset
has, so the chapters read synthetic and real data through the same readers.

Conventions, where the real formats need a value SynthRoad does not have:

* **Occlusion level** (KITTI ``occluded``): from ``Frame.occlusion``, the hidden fraction
  of the vehicle's pixels: 0 "fully visible" below 5 %, 1 "partly occluded" below 50 %,
  2 "largely occluded" otherwise (``OCCLUSION_THRESHOLDS``). KITTI's annotators judged
  the levels by eye and published no fractions; 5 % tolerates a few touching pixels,
  50 % splits "partly" from "largely" at half hidden.
* **Truncation level** (tracking labels): 0 in the image, 1 truncated (more than 0.1 %
  of the box outside, the tolerance absorbs float noise), 2 out of the image.
* **Calibration**: SynthRoad has one camera, so ``P0 = P1 = P2 = P3 = K [I | 0]``
  (zero stereo baseline) and ``R0_rect = I``. It has no lidar or IMU; ``Tr_velo_to_cam``
  and ``Tr_imu_to_velo`` are fixed KITTI-like transforms (``VELO_TO_CAM``,
  ``IMU_TO_VELO``) so the files are complete and the lidar code paths can be exercised.
* **Depth PNG** (``depth_2/``): the exact depth in KITTI's 16-bit format, with sky pixels
  and anything at or beyond ``SKY_DEPTH`` or the PNG's 256 m range written as 0 = "no
  measurement": those values are not measurements, and a saturated value would be wrong.
* **Semantic maps** (``semantic_thesis/``): uint8 indices into ``SEMANTIC_CLASSES`` (255 =
  ignore) as lossless PNG. This is SynthRoad's own layer; the folder is not called
  ``semantic/`` because the KITTI semantics benchmark's folder of that name holds
  Cityscapes labelIds.
* **MOTChallenge**: the 10-column MOT15 layout ``frame, id, x, y, w, h, conf, -1, -1, -1``
  with 1-based frames (the sequence's first frame is 1), ids = SynthRoad track ids, conf 1; JPEG
  frames in ``img1/`` as MOTChallenge ships them (lossy; use the KITTI tracking export
  for exact pixels).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .camvid import write_camvid_label
from .frame import SEMANTIC_CLASSES, VEHICLE_TYPES, Frame
from .image_io import DEPTH_PNG_SCALE, write_depth_png, write_image, write_label_png
from .kitti_calib import write_calib
from .kitti_labels import KittiObject, write_object_labels, write_tracking_labels
from .mot import write_mot, write_seqinfo
from .scene import FRAME_RATE, SKY_DEPTH

#: Upper bounds of the hidden fraction for KITTI occlusion levels 0 and 1.
OCCLUSION_THRESHOLDS = (0.05, 0.5)
TRUNCATION_TOLERANCE = 1e-3
#: Velodyne -> camera: axes x forward, y left, z up -> x right, y down, z forward; the
#: scanner 8 cm above and 27 cm behind the camera, as on KITTI's car (IJRR 2013, Fig. 3).
VELO_TO_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08],
                        [1.0, 0.0, 0.0, -0.27]])
#: IMU -> Velodyne: axes aligned, offsets of KITTI's OXTS unit.
IMU_TO_VELO = np.array([[1.0, 0.0, 0.0, -0.81], [0.0, 1.0, 0.0, 0.32],
                        [0.0, 0.0, 1.0, -0.80]])


def occlusion_level(fraction: float) -> int:
    """KITTI occlusion level (0, 1, 2) of a hidden-pixel fraction (``OCCLUSION_THRESHOLDS``)."""
    return int(np.searchsorted(OCCLUSION_THRESHOLDS, fraction, side="right"))


def truncation_level(fraction: float) -> int:
    """KITTI tracking truncation level: 0 in image, 1 truncated, 2 out of the image."""
    if fraction >= 1.0:
        return 2
    return int(fraction > TRUNCATION_TOLERANCE)


def frame_objects(frame: Frame, tracking: bool = False,
                  number: int | None = None) -> list[KittiObject]:
    """The vehicles of a Frame as KITTI objects.

    Args:
        tracking: add frame number and track id, and store truncation as a level.
        number: the frame number written (default ``frame.index``).
    """
    return [KittiObject(
        type=VEHICLE_TYPES[int(frame.labels[k])],
        truncated=(truncation_level(frame.truncation[k]) if tracking
                   else float(frame.truncation[k])),
        occluded=occlusion_level(frame.occlusion[k]),
        alpha=float(frame.alpha[k]),
        bbox=tuple(float(v) for v in frame.boxes[k]),
        dimensions=tuple(float(v) for v in frame.dimensions[k]),
        location=tuple(float(v) for v in frame.locations[k]),
        rotation_y=float(frame.rotation_y[k]),
        frame=int(frame.index if number is None else number) if tracking else None,
        track_id=int(frame.track_ids[k]) if tracking else None,
    ) for k in range(len(frame))]


def frame_calib(frame: Frame) -> dict[str, np.ndarray]:
    """KITTI calibration of a Frame (see the module docstring for the fixed values)."""
    projection = frame.P2
    return {"P0": projection, "P1": projection, "P2": projection, "P3": projection,
            "R0_rect": np.eye(3), "Tr_velo_to_cam": VELO_TO_CAM, "Tr_imu_to_velo": IMU_TO_VELO}


def measured_depth(frame: Frame) -> np.ndarray:
    """``Frame.depth`` with sky and unrepresentable depths set to 0 ("no measurement")."""
    max_depth = 65535 / DEPTH_PNG_SCALE
    depth = frame.depth.astype(np.float32)
    unmeasured = ((frame.semantic == SEMANTIC_CLASSES.index("sky"))
                  | (depth >= min(SKY_DEPTH, max_depth)))
    return np.where(unmeasured, np.float32(0), depth)


def export_kitti(synth, root: str | os.PathLike, n: int, start: int = 0) -> Path:
    """Write frames ``start .. start + n - 1`` as a KITTI object training split.

    Writes ``root/training/{image_2,label_2,calib,depth_2,semantic_thesis}/%06d.*``, read back
    by ``KittiObjectDataset(root)``.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    folder = root / "training"
    for i in range(start, start + n):
        frame = synth.frame(i)
        name = f"{i:06d}"
        write_image(folder / "image_2" / f"{name}.png", frame.image)
        write_object_labels(folder / "label_2" / f"{name}.txt", frame_objects(frame))
        write_calib(folder / "calib" / f"{name}.txt", frame_calib(frame))
        write_depth_png(folder / "depth_2" / f"{name}.png", measured_depth(frame))
        write_label_png(folder / "semantic_thesis" / f"{name}.png", frame.semantic)
    return root


def _sequence(synth, n_frames: int) -> list[Frame]:
    frames = list(synth.sequence(n_frames))
    if not frames:
        raise ValueError(f"a sequence needs at least one frame, got n_frames={n_frames}")
    if any(not np.allclose(f.K, frames[0].K) for f in frames):
        raise ValueError("a KITTI/MOT sequence has one calibration, but the frames' K differ")
    return frames


def export_kitti_tracking(synth, root: str | os.PathLike, n_frames: int,
                          sequence_id: int = 0) -> Path:
    """Write ``synth.sequence(n_frames)`` as one KITTI tracking training sequence.

    Writes ``root/training/image_02/%04d/%06d.png`` (frames numbered 0, 1, ... in order),
    ``label_02/%04d.txt`` and ``calib/%04d.txt`` with the tracking benchmark's key names
    (``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo``); read back by
    ``KittiTrackingDataset(root, sequence_id)``.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    folder, seq = root / "training", f"{sequence_id:04d}"
    frames = _sequence(synth, n_frames)
    objects = []
    for number, frame in enumerate(frames):
        write_image(folder / "image_02" / seq / f"{number:06d}.png", frame.image)
        objects += frame_objects(frame, tracking=True, number=number)
    write_tracking_labels(folder / "label_02" / f"{seq}.txt", objects)
    write_calib(folder / "calib" / f"{seq}.txt", frame_calib(frames[0]), style="tracking")
    return root


def export_mot(synth, root: str | os.PathLike, n_frames: int, name: str = "SynthRoad-01",
               frame_rate: float = FRAME_RATE) -> Path:
    """Write ``synth.sequence(n_frames)`` as a MOTChallenge training sequence.

    Writes ``root/<name>/img1/%06d.jpg`` (1-based), ``gt/gt.txt`` (MOT15 layout) and
    ``seqinfo.ini``; ``read_mot`` reads the ground truth back.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    folder = root / name
    frames = _sequence(synth, n_frames)
    rows = []
    for number, frame in enumerate(frames, start=1):
        write_image(folder / "img1" / f"{number:06d}.jpg", frame.image)
        for box, track_id in zip(frame.boxes.astype(np.float64), frame.track_ids):
            x1, y1, x2, y2 = box
            rows.append([number, track_id, x1, y1, x2 - x1, y2 - y1, 1, -1, -1, -1])
    write_mot(folder / "gt" / "gt.txt", np.array(rows, dtype=np.float64).reshape(-1, 10))
    height, width = frames[0].image.shape[:2]
    write_seqinfo(folder / "seqinfo.ini", name=name, seq_length=len(frames), width=width,
                  height=height, frame_rate=frame_rate)
    return root


def export_camvid(synth, root: str | os.PathLike, n: int, start: int = 0,
                  split: str = "train") -> Path:
    """Write frames ``start .. start + n - 1`` in CamVid's SegNet layout.

    Writes ``root/<split>/%06d.png`` and ``root/<split>annot/%06d.png`` (CamVid indices,
    the six classes mapped back by ``write_camvid_label``); read back by
    ``CamVidDataset(root, split)``.

    Returns:
        ``root`` as a Path.
    """
    root = Path(root)
    for i in range(start, start + n):
        frame = synth.frame(i)
        write_image(root / split / f"{i:06d}.png", frame.image)
        write_camvid_label(root / f"{split}annot" / f"{i:06d}.png", frame.semantic)
    return root
