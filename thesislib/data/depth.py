"""Depth datasets for chapter 3 (thesis §4.2.2): real KITTI depth, and SynthRoad through it.

Every dataset yields dicts ``{"image": [3, H, W] float32 ImageNet-normalised, "depth":
[1, H', W'] float32 metres, "mask": [1, H', W'] bool}``. The image is resized to the network's
input size; the ground truth keeps the resolution it is scored at (the KITTI protocol
up-samples the prediction to the ground truth, never the other way), unless
``depth_size`` asks for resizing (nearest neighbour, so sparse lidar stays sparse).

Real KITTI depth comes through the foundation's readers in one of three layouts:

* paired folders ``<root>/rgb/*.png`` + ``<root>/depth/*.png`` (16-bit, metres × 256;
  the bundled Metric3D sample);
* KITTI object ``<root>/training/{image_2,calib,velodyne}/`` (lidar projected into
  camera 2 with ``kitti.lidar_to_depth``) or with ``depth_2/`` PNGs: SynthRoad's frames
  take this path too (``synthroad_depth`` exports and reads them back);
* the Eigen split as BTS/NeWCRFs list it: a text file of ``image_rel depth_rel [focal]``
  lines, relative to an image root and a depth root (``pairs_from_split_file``).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from thesislib.data import kitti
from thesislib.data.image_io import read_depth_png, read_image
from thesislib.data.synthetic import SynthRoad

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "DepthPairs", "KittiLidarDepth", "normalize_image",
           "pairs_from_folders", "pairs_from_split_file", "resize_depth", "synthroad_depth"]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def normalize_image(image: np.ndarray, size: tuple[int, int] | None = None) -> torch.Tensor:
    """``[H, W, 3]`` uint8 RGB → ``[3, h, w]`` float32 ImageNet-normalised, resized to ``size``.

    Its inverse, for pictures: ``image_io.tensor_to_image(x, mean=IMAGENET_MEAN, std=IMAGENET_STD)``.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"expected an [H, W, 3] uint8 RGB image, got {image.shape} {image.dtype}")
    if size is not None and tuple(image.shape[:2]) != tuple(size):
        image = cv2.resize(image, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    x = (image.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))  # 3, h, w


def resize_depth(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize, so no invented depth appears between sparse samples."""
    return cv2.resize(depth, (size[1], size[0]), interpolation=cv2.INTER_NEAREST)


def _item(image: np.ndarray, depth: np.ndarray, size, depth_size) -> dict[str, torch.Tensor]:
    if depth_size is not None:
        depth = resize_depth(depth, depth_size)
    depth = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None]  # 1, H', W'
    valid = torch.isfinite(depth) & (depth > 0)
    return {"image": normalize_image(image, size), "depth": torch.where(valid, depth, 0.0), "mask": valid}


class DepthPairs(Dataset):
    """Real images with 16-bit depth PNGs (KITTI annotated depth or projected lidar).

    Args:
        pairs: ``(image_path, depth_path)`` tuples.
        size: network input ``(H, W)`` (multiples of 32).
        depth_size: resize the ground truth too (for training); None keeps its resolution.
    """

    def __init__(self, pairs: list[tuple[Path, Path]], size: tuple[int, int],
                 depth_size: tuple[int, int] | None = None):
        if not pairs:
            raise ValueError("no (image, depth) pairs given")
        self.pairs, self.size, self.depth_size = list(pairs), tuple(size), depth_size

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        image_path, depth_path = self.pairs[i]
        return _item(read_image(image_path), read_depth_png(depth_path), self.size, self.depth_size)

    def rgb(self, i: int) -> np.ndarray:
        return read_image(self.pairs[i][0])


def pairs_from_folders(root: str | os.PathLike, image_dir: str = "rgb", depth_dir: str = "depth"
                       ) -> list[tuple[Path, Path]]:
    """Pairs of ``root/image_dir/X.png`` and ``root/depth_dir/X.png`` with the same stem."""
    root = Path(root)
    for folder in (image_dir, depth_dir):
        if not (root / folder).is_dir():
            raise FileNotFoundError(f"{root / folder} not found; expected {root}/{image_dir}/*.png "
                                    f"beside {root}/{depth_dir}/*.png (16-bit, metres x 256)")
    pairs = [(p, root / depth_dir / p.name) for p in sorted((root / image_dir).glob("*.png"))
             if (root / depth_dir / p.name).exists()]
    if not pairs:
        raise FileNotFoundError(f"no image in {root / image_dir} has a depth PNG of the same name")
    return pairs


def pairs_from_split_file(split_file: str | os.PathLike, image_root: str | os.PathLike,
                          depth_root: str | os.PathLike) -> list[tuple[Path, Path]]:
    """Pairs from a BTS-style Eigen split list (``image_rel depth_rel [focal]`` per line).

    Lines whose depth is ``None`` (no ground truth) or whose files are missing are skipped.
    """
    pairs = []
    for line in Path(split_file).read_text().splitlines():
        parts = line.split()
        if len(parts) < 2 or parts[1] == "None":
            continue
        image, depth = Path(image_root) / parts[0], Path(depth_root) / parts[1]
        if image.exists() and depth.exists():
            pairs.append((image, depth))
    if not pairs:
        raise FileNotFoundError(f"none of the pairs listed in {split_file} exist under "
                                f"{image_root} and {depth_root}")
    return pairs


class KittiLidarDepth(Dataset):
    """KITTI object frames with their depth: ``depth_2`` PNGs where present (SynthRoad's
    exports, exact), else the Velodyne scan projected into camera 2 (the KITTI depth recipe,
    ``kitti.lidar_to_depth``).

    Args:
        root: KITTI object root (None: ``$THESISLIB_KITTI_ROOT``).
        size: network input ``(H, W)``; the ground truth keeps its own resolution.
        preload: read every frame now and keep it in memory (the folder may then go away).
    """

    def __init__(self, root: str | os.PathLike | None, size: tuple[int, int], split: str = "training",
                 preload: bool = False):
        self.objects, self.size = kitti.KittiObjectDataset(root, split), tuple(size)
        self._cache = [self._load(i) for i in range(len(self.objects))] if preload else None

    def __len__(self) -> int:
        return len(self.objects)

    def _load(self, i: int) -> tuple[dict[str, torch.Tensor], np.ndarray, np.ndarray | None]:
        sample = self.objects[i]
        if sample.depth is not None:
            depth = sample.depth
        elif sample.velodyne is not None:
            depth = kitti.lidar_to_depth(sample.velodyne, sample.calib, sample.image.shape)
        else:
            raise FileNotFoundError(f"frame {sample.frame_id} has neither depth_2/ nor velodyne/")
        return _item(sample.image, depth, self.size, None), sample.image, sample.semantic

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return (self._cache[i] if self._cache is not None else self._load(i))[0]

    def rgb(self, i: int) -> np.ndarray:
        return (self._cache[i] if self._cache is not None else self._load(i))[1]

    def semantic(self, i: int) -> np.ndarray | None:
        """The six-class label map where the dataset has one (SynthRoad exports do)."""
        return (self._cache[i] if self._cache is not None else self._load(i))[2]


def synthroad_depth(size: tuple[int, int], n: int, start: int = 0, seed: int = 0) -> KittiLidarDepth:
    """SynthRoad frames ``start .. start + n - 1`` written as a KITTI object dataset and read
    back through the KITTI reader (one path for real and synthetic data): exact depth in
    ``depth_2`` with sky as 0 = no measurement, like real KITTI. Held in memory."""
    with tempfile.TemporaryDirectory(prefix="synthroad_depth_") as tmp:
        root = SynthRoad(seed=seed, size=size).export_kitti(tmp, n=n, start=start)
        return KittiLidarDepth(root, size, preload=True)
