"""Pinhole geometry: the classical monocular ranging a learnt distance must beat (thesis §2.10).

A calibrated camera ranges an object from one image by similar triangles (§2.10, "calibrating
the camera's internal and external parameters"). With focal lengths ``f_x, f_y`` and principal
point ``c_x, c_y`` in pixels of the network input (KITTI's ``P2`` scaled by the letterbox,
``DetectionDataset(distance=...)``'s ``camera``), two estimates need nothing but a box:

* **box height** (a known object size): ``d = f_y * H / h``, ``h`` the box height in pixels
  and ``H`` a class height prior in metres. :func:`fit_height_prior` fits ``H`` on training
  frames (the median of ``d h / f_y`` over their boxes), so the baseline is calibrated on the
  same data as the network;
* **ground contact** (a flat road): ``d = f_y * h_cam / (y_2 - c_y)``, the box's bottom edge
  ``y_2`` taken as where the vehicle touches a flat road seen by a camera ``h_cam`` metres
  above it with its optical axis parallel to the road (SynthRoad's camera exactly; KITTI's
  approximately, 1.65 m, ``data.scene.CAMERA_HEIGHT``, Geiger et al. 2012). It ranges the
  nearest bottom corner, not the bottom-face centre that KITTI's ``location`` labels, so it is
  biased short by about half a vehicle length; a box whose bottom is not below the horizon
  falls back to the box height.

Both are clipped to ``(0, max_distance]``, the range of the learnt head. The distance chapter
(``tasks.distance.evaluate_distance``) scores them beside the network on the same boxes.
"""
from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from thesislib.data.scene import CAMERA_HEIGHT

__all__ = ["BASELINES", "fit_height_prior", "pinhole_distance"]

#: The pinhole baselines of the module docstring.
BASELINES = ("height", "ground")


def fit_height_prior(dataset: Dataset) -> float:
    """The height prior ``H`` (metres) of the box-height baseline: the median of
    ``d * h / f_y`` over every box of ``dataset`` with a distance (the module docstring).

    A flipping training set gives the same prior (heights, distances and ``f_y`` do not change
    under a horizontal flip), and the fit leaves torch's RNG as it found it: the flips it
    draws would otherwise move every later draw of the training that follows."""
    ratios = []
    with torch.random.fork_rng(devices=[]):
        for i in range(len(dataset)):
            item = dataset[i]
            ok = torch.isfinite(item["distances"])
            heights = item["boxes"][ok, 3] - item["boxes"][ok, 1]
            ratios.append((item["distances"][ok] * heights / item["camera"][1]).numpy())
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    if len(ratios) == 0:
        raise ValueError("the dataset has no box with a distance to fit a height prior on")
    return float(np.median(ratios))


def pinhole_distance(boxes: torch.Tensor, camera: torch.Tensor, method: str = "height", height_prior: float = 1.53,
                     camera_height: float = CAMERA_HEIGHT, max_distance: float = 100.0) -> torch.Tensor:
    """Distances (metres) of ``[N, 4]`` xyxy boxes from pinhole geometry (the module docstring).

    Args:
        boxes: ``[N, 4]`` pixels of the network input.
        camera: ``[4]`` ``fx, fy, cx, cy`` in the same pixels (a dataset item's ``camera``).
        method: ``"height"`` (box height and ``height_prior``) or ``"ground"`` (bottom edge,
            ``camera_height``; falls back to ``"height"`` at or above the horizon).
        height_prior: ``H`` in metres (1.53: KITTI's mean car height).
    """
    if method not in BASELINES:
        raise ValueError(f"method must be one of {BASELINES}, got {method!r}")
    fy, cy = float(camera[1]), float(camera[3])
    by_height = fy * height_prior / (boxes[:, 3] - boxes[:, 1]).clamp(min=1.0)  # [N]
    if method == "height":
        distance = by_height
    else:
        below = boxes[:, 3] - cy  # [N] pixels below the horizon
        distance = torch.where(below >= 1.0, fy * camera_height / below.clamp(min=1.0), by_height)
    return distance.clamp(1e-3, max_distance)
