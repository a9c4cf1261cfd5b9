"""Detection datasets for the vehicle detector (thesis §4.2.3): images and boxes as tensors.

Two on-disk layouts, read through the same class:

* KITTI object (``training/{image_2,label_2,calib}/``), what ``SynthRoad.export_kitti``
  writes and what the KITTI download holds; read with ``kitti.KittiObjectDataset``;
* YOLO (``images/*.png|jpg`` beside ``labels/*.txt`` rows ``class cx cy w h``, normalised).

Each sample is letterboxed to a fixed ``(H, W)`` (resized to fit, keeping the aspect ratio,
and padded at the bottom and right with grey 114, as YOLOv5) so that both sides are
multiples of 32. Boxes are clipped to the image; boxes left with no area are dropped, and
boxes with x2 < x1 raise ``ValueError`` (a broken label file must not train silently).

Distance targets (the distance chapter, §3.1.4; ``DetectionDataset(distance=...)``) come from
KITTI's ``location``, the bottom-face centre of the 3-D box in camera coordinates:
``"z"`` is its forward distance (the default of the chapter: what KITTI ranging papers
and SynthRoad's ``Frame.distances`` call distance), ``"euclidean"`` its norm
``sqrt(x^2 + y^2 + z^2)``. The thesis does not say which it uses. A box keeps its place as a
detection target but gets distance NaN ("no distance": the distance loss and the distance
metrics skip it) when the distance is not finite, is <= 0 (KITTI's -1000 placeholder, an
object behind the camera with negative z, or a 0 that marks a missing value), or exceeds
``max_distance`` (a sigmoid-bounded head cannot represent it, and clipping it would teach a
wrong value). YOLO-format folders carry no distances: all NaN. DontCare rows never reach
this point: they are not in the class map.
"""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from thesislib.data.image_io import read_image
from thesislib.data.kitti import KittiObjectDataset
from thesislib.data.synthetic import SynthRoad

__all__ = ["DISTANCE_KINDS", "HELD_OUT_START", "DetectionDataset", "VEHICLE_CLASS_MAP", "collate_detection",
           "kitti_moderate", "letterbox", "object_distance", "open_detection_folder", "synthroad_detection"]

#: KITTI types counted as the thesis' single class "vehicle"; other types are not targets.
VEHICLE_CLASS_MAP = {"Car": 0, "Van": 0, "Truck": 0}
#: The first SynthRoad frame index of every held-out split: scenes no training split reaches
#: (training splits start at 0 and hold far fewer frames).
HELD_OUT_START = 10**6
#: What ``DetectionDataset(distance=...)`` may read from a KITTI ``location`` (module docstring).
DISTANCE_KINDS = ("z", "euclidean")


def object_distance(location, kind: str = "z", max_distance: float | None = None) -> float:
    """The distance target of one KITTI ``location`` ``(x, y, z)``, metres, or NaN when it has
    none (not finite, <= 0, or beyond ``max_distance``; the module docstring)."""
    if kind not in DISTANCE_KINDS:
        raise ValueError(f"distance must be one of {DISTANCE_KINDS} or None, got {kind!r}")
    x, y, z = (float(v) for v in location)
    value = z if kind == "z" else float(np.sqrt(x * x + y * y + z * z))
    if kind == "euclidean" and z <= 0:  # behind the camera: its norm is positive but no range ahead
        value = -1.0
    if not np.isfinite(value) or value <= 0 or (max_distance is not None and value > max_distance):
        return float("nan")
    return value


def letterbox(image: np.ndarray, boxes: np.ndarray, size: tuple[int, int]
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """Resize ``image`` ``[H0, W0, 3]`` to fit ``size`` ``(H, W)`` keeping its aspect ratio,
    pad bottom/right with 114; returns the image, the scaled boxes ``[N, 4]`` and the scale."""
    h0, w0 = image.shape[:2]
    scale = min(size[0] / h0, size[1] / w0)
    h, w = round(h0 * scale), round(w0 * scale)
    if (h, w) != (h0, w0):
        image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    out = np.full((size[0], size[1], 3), 114, dtype=np.uint8)
    out[:h, :w] = image
    return out, np.asarray(boxes, dtype=np.float32).reshape(-1, 4) * scale, scale


def _clean_boxes(boxes: np.ndarray, labels: np.ndarray, height: int, width: int, source: str,
                 *extra: np.ndarray) -> tuple[np.ndarray, ...]:
    """Clip boxes to the image and drop those left without area, with their labels and any
    ``extra`` per-box arrays (distances)."""
    if ((boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])).any():
        raise ValueError(f"{source}: a box has x2 < x1 or y2 < y1")
    boxes = boxes.copy()
    boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, width)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, height)
    keep = (boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)
    return (boxes[keep], labels[keep]) + tuple(e[keep] for e in extra)


class _YoloFolder:
    """``images/`` + ``labels/`` (YOLO txt); items ``(name, image, boxes xyxy px, labels)``."""

    def __init__(self, root: Path) -> None:
        self.images = sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        self.labels = root / "labels"

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        path = self.images[i]
        image = read_image(path)
        h, w = image.shape[:2]
        label_file = self.labels / f"{path.stem}.txt"
        empty = not label_file.exists() or label_file.stat().st_size == 0
        rows = np.zeros((0, 5)) if empty else np.loadtxt(label_file, ndmin=2)
        if rows.shape[1] != 5:
            raise ValueError(f"{label_file}: expected rows 'class cx cy w h', got {rows.shape[1]} columns")
        cx, cy, bw, bh = rows[:, 1] * w, rows[:, 2] * h, rows[:, 3] * w, rows[:, 4] * h
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1)
        return path.stem, image, boxes, rows[:, 0].astype(np.int64)


def open_detection_folder(root: str | os.PathLike, split: str = "training"):
    """The KITTI-object or YOLO-format dataset at ``root`` (chosen by its folders)."""
    root = Path(root)
    if (root / "images").is_dir() and (root / "labels").is_dir():
        return _YoloFolder(root)
    return KittiObjectDataset(root, split=split)


class DetectionDataset(Dataset):
    """Letterboxed images and their vehicle boxes.

    Args:
        source: a ``KittiObjectDataset``, a YOLO folder (``open_detection_folder``) or a path.
        size: ``(H, W)``, multiples of 32.
        class_map: KITTI type -> class index; types not in it are dropped (KITTI sources).
        flip: mirror horizontally with probability 0.5 (training augmentation; draws from
            torch's global RNG, which the Trainer seeds).
        min_height, max_occlusion, max_truncation: KITTI-style difficulty (KITTI sources): keep
            objects at least ``min_height`` pixels tall (after letterboxing), with ``occluded``
            and ``truncated`` at most these. KITTI's "moderate" is 25 px of 375 (6.7 % of the
            image height), occlusion <= 1, truncation <= 0.3; the defaults keep everything.
        distance: ``None`` (no distances, the detection chapter), ``"z"`` or ``"euclidean"``
            (the distance chapter; the module docstring gives the handling of bad values).
        max_distance: distances beyond it become NaN (``None``: no upper limit).
        cache: keep every decoded image and its labels in memory after the first read
            (YOLOv5's ``--cache ram``): later epochs skip reading and decoding the files, a
            tenth of a small detector's training time on a CPU; KITTI's 7,481 frames need
            about 10 GB.

    Each item is a dict: ``image`` ``[3, H, W]`` float in [0, 1], ``boxes`` ``[N, 4]``
    xyxy pixels of the letterboxed image, ``labels`` ``[N]``, ``name``; with ``distance``
    also ``distances`` ``[N]`` float metres (NaN: none) and ``camera`` ``[4]``, the intrinsics
    ``fx, fy, cx, cy`` of the letterboxed image (KITTI ``P2`` times the letterbox scale; NaN for
    YOLO folders), which the pinhole baseline of the distance chapter needs.
    """

    def __init__(self, source, size: tuple[int, int] = (128, 416),
                 class_map: dict[str, int] = VEHICLE_CLASS_MAP, flip: bool = False, min_height: float = 0.0,
                 max_occlusion: int = 3, max_truncation: float = 1.0, distance: str | None = None,
                 max_distance: float | None = None, cache: bool = False) -> None:
        if size[0] % 32 or size[1] % 32:
            raise ValueError(f"size {size} must be multiples of 32 (the detector's stride)")
        if distance is not None and distance not in DISTANCE_KINDS:
            raise ValueError(f"distance must be one of {DISTANCE_KINDS} or None, got {distance!r}")
        self.distance, self.max_distance = distance, max_distance
        self.source = open_detection_folder(source) if isinstance(source, (str, os.PathLike)) else source
        self.size, self.class_map, self.flip = tuple(size), dict(class_map), flip
        self.min_height, self.max_occlusion, self.max_truncation = min_height, max_occlusion, max_truncation
        self._cache: dict[int, tuple] | None = {} if cache else None

    def __len__(self) -> int:
        return len(self.source)

    def raw(self, i: int) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
        """``(name, image, boxes, labels)`` before letterboxing (difficulty filter applied)."""
        return self._raw(i)[:4]

    def _raw(self, i: int) -> tuple:
        """``raw`` plus the ``[N]`` distances (NaN where there is none, all NaN without
        ``distance``) and the ``[4]`` intrinsics ``fx, fy, cx, cy`` of the original image."""
        if self._cache is None:
            return self._read(i)
        if i not in self._cache:
            self._cache[i] = self._read(i)
        return self._cache[i]

    def _read(self, i: int) -> tuple:
        item = self.source[i]
        if isinstance(item, tuple):
            return item + (np.full(len(item[3]), np.nan, np.float32), np.full(4, np.nan))
        scale = min(self.size[0] / item.image.shape[0], self.size[1] / item.image.shape[1])
        objects = [o for o in item.objects or [] if o.type in self.class_map
                   and (o.bbox[3] - o.bbox[1]) * scale >= self.min_height
                   and o.occluded <= self.max_occlusion and o.truncated <= self.max_truncation]
        boxes = np.array([o.bbox for o in objects], dtype=np.float32).reshape(-1, 4)
        labels = np.array([self.class_map[o.type] for o in objects], dtype=np.int64)
        distances = np.array([object_distance(o.location, self.distance, self.max_distance) if self.distance
                              else np.nan for o in objects], dtype=np.float32)
        P2 = item.calib["P2"]
        return item.frame_id, item.image, boxes, labels, distances, P2[[0, 1, 0, 1], [0, 1, 2, 2]]

    def __getitem__(self, i: int) -> dict:
        name, image, boxes, labels, distances, camera = self._raw(i)
        boxes, labels, distances = _clean_boxes(np.asarray(boxes, np.float32), labels, *image.shape[:2], f"{name}",
                                                distances)
        image, boxes, scale = letterbox(image, boxes, self.size)
        camera = np.asarray(camera, np.float64) * scale  # [4] fx, fy, cx, cy of the letterboxed image
        if self.flip and torch.rand(()) < 0.5:
            image = image[:, ::-1]
            boxes = np.stack([self.size[1] - boxes[:, 2], boxes[:, 1], self.size[1] - boxes[:, 0], boxes[:, 3]], 1)
            camera[2] = self.size[1] - camera[2]
        item = dict(image=torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255,  # [3, H, W]
                    boxes=torch.from_numpy(boxes.astype(np.float32)).reshape(-1, 4),
                    labels=torch.from_numpy(labels), name=name)
        if self.distance is not None:
            item.update(distances=torch.from_numpy(distances.astype(np.float32)),
                        camera=torch.tensor(camera, dtype=torch.float32))
        return item


def collate_detection(samples: list[dict]) -> dict:
    """A batch: ``image`` ``[B, 3, H, W]``, ``targets`` ``[M, 6]`` rows ``image_index, class,
    x1, y1, x2, y2`` (what ``losses.YOLOLoss`` reads), and the per-image ``boxes``/``labels``.

    Samples with ``distances`` (``DetectionDataset(distance=...)``) give ``[M, 7]`` targets
    whose last column is the distance in metres (NaN: none), and per-image ``distances``."""
    with_distance = all("distances" in s for s in samples) and len(samples) > 0
    targets = [torch.cat([torch.full((len(s["labels"]), 1), float(i)), s["labels"][:, None].float(), s["boxes"]]
                         + ([s["distances"][:, None]] if with_distance else []), 1)
               for i, s in enumerate(samples)]
    batch = dict(image=torch.stack([s["image"] for s in samples]),
                 targets=torch.cat(targets) if targets else torch.zeros(0, 6),  # [M, 6] or [M, 7]
                 boxes=[s["boxes"] for s in samples], labels=[s["labels"] for s in samples],
                 name=[s["name"] for s in samples])
    if with_distance:
        batch.update(distances=[s["distances"] for s in samples], camera=torch.stack([s["camera"] for s in samples]))
    return batch


def kitti_moderate(image_height: int) -> dict:
    """KITTI's "moderate" difficulty as ``DetectionDataset`` filters: at least 25 px of 375
    tall (6.7 % of the image height), at most partly occluded (``occluded`` <= 1), at most
    30 % truncated. The detection and distance chapters train and score on it."""
    return dict(min_height=0.067 * image_height, max_occlusion=1, max_truncation=0.3)


def synthroad_detection(folder: str | os.PathLike, size: tuple[int, int], n_train: int, n_val: int,
                        seed: int = 0, **dataset_options) -> tuple[DetectionDataset, DetectionDataset]:
    """The detection chapters' data: SynthRoad frames written as KITTI object folders under
    ``folder`` (``train/`` frames ``0 .. n_train - 1``, ``val/`` from :data:`HELD_OUT_START`) and
    read back through the KITTI reader with the :func:`kitti_moderate` filter.

    The training set flips (``flip=True``); ``dataset_options`` go to both sets (e.g.
    ``distance="z"``, ``max_distance``, ``cache``).
    """
    folder, size = Path(folder), tuple(size)
    synth = SynthRoad(seed=seed, size=size)
    synth.export_kitti(folder / "train", n_train)
    synth.export_kitti(folder / "val", n_val, start=HELD_OUT_START)
    options = {**kitti_moderate(size[0]), **dataset_options}
    return (DetectionDataset(folder / "train", size, flip=True, **options),
            DetectionDataset(folder / "val", size, **options))
