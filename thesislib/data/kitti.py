"""KITTI object and tracking datasets, as laid out by the KITTI downloads.

The readers and writers of the single file formats live in ``kitti_labels``,
``kitti_calib`` and ``image_io``; they are re-exported here so that
``from thesislib.data.kitti import read_calib`` works. The datasets are plain indexable
Python objects (no torch), listing frames by the image files present, so sparse frame
ids (the bundled tracking sample has frames 10, 15, 20) work. The distance and
tracking chapters (thesis §4.2.3, §4.2.4) read SynthRoad exports and real KITTI through
these same classes.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .image_io import read_depth_png, read_image, read_label_png, write_depth_png, write_image
from .kitti_calib import (lidar_to_depth, project_velo_to_image, read_calib, read_velodyne,
                          write_calib)
from .kitti_labels import (KittiObject, read_object_labels, read_tracking_labels,
                           write_object_labels, write_tracking_labels)
from .paths import dataset_root, require_folders

__all__ = [
    "KittiObject", "read_object_labels", "write_object_labels", "read_tracking_labels",
    "write_tracking_labels", "read_calib", "write_calib", "read_velodyne",
    "project_velo_to_image", "lidar_to_depth", "read_depth_png", "write_depth_png",
    "read_image", "write_image", "KittiObjectSample", "KittiObjectDataset",
    "KittiTrackingSample", "KittiTrackingDataset",
]

OBJECT_ENV = "THESISLIB_KITTI_ROOT"
TRACKING_ENV = "THESISLIB_KITTI_TRACKING_ROOT"
OBJECT_LAYOUT = """\
<root>/                      KITTI 3D object benchmark (data_object_*.zip unpacked)
  <split>/                   'training' or 'testing'
    image_2/000000.png ...   left colour images
    label_2/000000.txt ...   labels (training only)
    calib/000000.txt ...     calibration
    velodyne/000000.bin ...  lidar scans (optional)
    depth_2/000000.png ...   16-bit depth PNGs (optional, SynthRoad exports)
    semantic_thesis/000000.png ... uint8 six-class label maps (optional; SynthRoad writes them.
        Not KITTI-semantics' own `semantic/`, which holds Cityscapes labelIds)"""
TRACKING_LAYOUT = """\
<root>/                            KITTI tracking benchmark (data_tracking_*.zip unpacked)
  <split>/                         'training' or 'testing'
    image_02/<seq>/000000.png ...  left colour images of sequence <seq> (e.g. 0001)
    label_02/<seq>.txt             labels of the whole sequence (training only)
    calib/<seq>.txt                calibration of the sequence"""


@dataclass
class KittiObjectSample:
    """One object-benchmark frame. Optional layers are None where the folder is absent.

    Attributes:
        frame_id: file stem, e.g. ``"000004"``.
        image: ``[H, W, 3]`` uint8 RGB.
        objects: labels (None for the unlabelled 'testing' split).
        calib: as returned by ``read_calib``.
        velodyne: ``[N, 4]`` float32 or None.
        depth: ``[H, W]`` float32 metres (0 = no data) or None.
        semantic: ``[H, W]`` uint8 six-class labels or None.
    """

    frame_id: str
    image: np.ndarray
    objects: list[KittiObject] | None
    calib: dict[str, np.ndarray]
    velodyne: np.ndarray | None = None
    depth: np.ndarray | None = None
    semantic: np.ndarray | None = None


class KittiObjectDataset:
    """KITTI 3D object benchmark frames: ``root/<split>/{image_2,label_2,calib}/``.

    Args:
        root: dataset root; None reads ``$THESISLIB_KITTI_ROOT``.
        split: ``"training"`` or ``"testing"`` (no labels).

    Raises:
        FileNotFoundError: the root or a required subfolder is missing; the message shows
            the expected layout.
    """

    def __init__(self, root: str | os.PathLike | None = None, split: str = "training"):
        root = dataset_root(OBJECT_ENV, root, dataset="KITTI object", layout=OBJECT_LAYOUT)
        self.folder = root / split
        self.labelled = split != "testing"
        required = [split, f"{split}/image_2", f"{split}/calib"]
        if self.labelled:
            required.append(f"{split}/label_2")
        require_folders(root, required, dataset="KITTI object", env_var=OBJECT_ENV,
                        layout=OBJECT_LAYOUT)
        self.frame_ids = sorted(p.stem for p in (self.folder / "image_2").glob("*.png"))

    def __len__(self) -> int:
        return len(self.frame_ids)

    def _optional(self, folder: str, frame_id: str, suffix: str, reader):
        path = self.folder / folder / f"{frame_id}{suffix}"
        return reader(path) if path.exists() else None

    def __getitem__(self, i: int) -> KittiObjectSample:
        frame_id = self.frame_ids[i]
        return KittiObjectSample(
            frame_id=frame_id,
            image=read_image(self.folder / "image_2" / f"{frame_id}.png"),
            objects=(read_object_labels(self.folder / "label_2" / f"{frame_id}.txt")
                     if self.labelled else None),
            calib=read_calib(self.folder / "calib" / f"{frame_id}.txt"),
            velodyne=self._optional("velodyne", frame_id, ".bin", read_velodyne),
            depth=self._optional("depth_2", frame_id, ".png", read_depth_png),
            semantic=self._optional("semantic_thesis", frame_id, ".png", read_label_png),
        )


@dataclass
class KittiTrackingSample:
    """One frame of a tracking sequence.

    Attributes:
        frame: frame number (from the image file name).
        image: ``[H, W, 3]`` uint8 RGB.
        objects: this frame's labels with ``track_id`` (None for 'testing').
        calib: the sequence's calibration.
    """

    frame: int
    image: np.ndarray
    objects: list[KittiObject] | None
    calib: dict[str, np.ndarray]


class KittiTrackingDataset:
    """One KITTI tracking sequence: ``image_02/<seq>/``, ``label_02/<seq>.txt``,
    ``calib/<seq>.txt``.

    Args:
        root: dataset root; None reads ``$THESISLIB_KITTI_TRACKING_ROOT``.
        sequence: sequence number or its 4-digit name (``1`` or ``"0001"``).
        split: ``"training"`` or ``"testing"`` (no labels).

    Attributes:
        frames: the frame numbers present, sorted.
        objects: every label row of the sequence, DontCare included.
        calib: the sequence's calibration.

    Raises:
        FileNotFoundError: the root, a folder or the sequence's files are missing.
    """

    def __init__(self, root: str | os.PathLike | None = None, sequence: int | str = 0,
                 split: str = "training"):
        root = dataset_root(TRACKING_ENV, root, dataset="KITTI tracking",
                            layout=TRACKING_LAYOUT)
        self.sequence = f"{int(sequence):04d}"
        folder = root / split
        self.labelled = split != "testing"
        required = [f"{split}/image_02/{self.sequence}", f"{split}/calib/{self.sequence}.txt"]
        if self.labelled:
            required.append(f"{split}/label_02/{self.sequence}.txt")
        require_folders(root, required, dataset="KITTI tracking", env_var=TRACKING_ENV,
                        layout=TRACKING_LAYOUT)
        self.image_folder = folder / "image_02" / self.sequence
        self.frames = sorted(int(p.stem) for p in self.image_folder.glob("*.png"))
        self.calib = read_calib(folder / "calib" / f"{self.sequence}.txt")
        self.objects = (read_tracking_labels(folder / "label_02" / f"{self.sequence}.txt")
                        if self.labelled else None)
        self._by_frame: dict[int, list[KittiObject]] = {}
        for obj in self.objects or []:
            self._by_frame.setdefault(obj.frame, []).append(obj)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> KittiTrackingSample:
        frame = self.frames[i]
        return KittiTrackingSample(
            frame=frame,
            image=read_image(self.image_folder / f"{frame:06d}.png"),
            objects=self._by_frame.get(frame, []) if self.labelled else None,
            calib=self.calib,
        )
