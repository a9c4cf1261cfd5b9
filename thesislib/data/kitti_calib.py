"""KITTI calibration files, Velodyne scans, and lidar -> sparse depth maps.

A KITTI point ``X`` (Velodyne frame, homogeneous) projects into the rectified colour
camera 2 as ``P2 · R0_rect · Tr_velo_to_cam · X`` (Geiger et al., "Vision meets Robotics:
The KITTI Dataset", IJRR 2013, Eq. 7), with ``R0_rect`` padded to 4x4 and
``Tr_velo_to_cam`` to 4x4 by a ``[0 0 0 1]`` row. Projected depth maps like this are the
sparse ground truth of the depth chapter (thesis §4.2.2) and the per-vehicle distance
checks of the distance chapter (§4.2.4).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

#: Matrix shapes of the keys every object/tracking calibration file must have.
REQUIRED_KEYS = {"P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4),
                 "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4)}
OPTIONAL_KEYS = {"Tr_imu_to_velo": (3, 4)}
#: Tracking-benchmark spelling -> object-benchmark spelling of the same matrix.
TRACKING_KEY_NAMES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam",
                      "Tr_imu_velo": "Tr_imu_to_velo"}


def read_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read an object (``calib/000000.txt``) or tracking (``calib/0000.txt``) calibration.

    Lines are ``key: v1 v2 ...`` or, as in the tracking benchmark, ``key v1 v2 ...``.
    The tracking names ``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo`` are also exposed as
    ``R0_rect``, ``Tr_velo_to_cam``, ``Tr_imu_to_velo``. Known keys are reshaped to their
    matrices; other numeric keys are kept as flat arrays, non-numeric lines are skipped.

    Returns:
        ``{key: float64 array}`` with at least ``P0..P3`` ``[3, 4]``, ``R0_rect``
        ``[3, 3]``, ``Tr_velo_to_cam`` ``[3, 4]`` (and ``Tr_imu_to_velo`` if present).

    Raises:
        ValueError: a required key is missing or a known key has the wrong value count;
            the message names the file and the key.
    """
    path = Path(path)
    calib: dict[str, np.ndarray] = {}
    shapes = {**REQUIRED_KEYS, **OPTIONAL_KEYS}
    with open(path) as f:
        for lineno, line in enumerate(f, start=1):
            if not line.strip():
                continue
            if ":" in line:
                key, rest = line.split(":", 1)
            else:
                key, rest = (line.split(None, 1) + [""])[:2]
            key = key.strip()
            try:
                values = np.array(rest.split(), dtype=np.float64)
            except ValueError:
                continue  # e.g. raw-data 'calib_time: 09-Jan-2012 13:57:47'
            name = TRACKING_KEY_NAMES.get(key, key)
            if name in shapes:
                shape = shapes[name]
                if values.size != shape[0] * shape[1]:
                    raise ValueError(f"{path}, line {lineno}: key '{key}' needs "
                                     f"{shape[0] * shape[1]} values, got {values.size}")
                values = values.reshape(shape)
            calib[key] = values
            calib[name] = values
    for key in REQUIRED_KEYS:
        if key not in calib:
            raise ValueError(f"{path}: calibration key '{key}' is missing (found "
                             f"{sorted(calib)})")
    return calib


def write_calib(path: str | os.PathLike, calib: dict[str, np.ndarray],
                style: str = "object") -> Path:
    """Write ``P0..P3``, ``R0_rect``, ``Tr_velo_to_cam`` (and ``Tr_imu_to_velo``).

    Values use KITTI's ``%.12e``, so a round trip is exact to 12 significant digits.

    Args:
        calib: a dict as returned by ``read_calib`` (object names required).
        style: ``"object"`` writes ``key: values`` with the object names; ``"tracking"``
            writes ``P0:``..``P3:`` and then ``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo``
            without a colon, as the official tracking benchmark files do.
    """
    if style not in ("object", "tracking"):
        raise ValueError(f"style must be 'object' or 'tracking', got {style!r}")
    to_tracking = {v: k for k, v in TRACKING_KEY_NAMES.items()}
    shapes = {**REQUIRED_KEYS, **OPTIONAL_KEYS}
    lines = []
    for key, shape in shapes.items():
        if key not in calib:
            if key in REQUIRED_KEYS:
                raise ValueError(f"{path}: calibration key '{key}' is missing")
            continue
        values = np.asarray(calib[key], dtype=np.float64)
        if values.size != shape[0] * shape[1]:
            raise ValueError(f"{path}: key '{key}' needs a {shape} matrix, got {values.shape}")
        text = " ".join(f"{v:.12e}" for v in values.ravel())
        name = to_tracking.get(key, key) if style == "tracking" else key
        sep = " " if name in TRACKING_KEY_NAMES else ": "
        lines.append(f"{name}{sep}{text}\n")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(lines))
    return path


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """Read a Velodyne scan ``velodyne/000000.bin`` as ``[N, 4]`` float32 x, y, z, reflectance.

    Raises:
        ValueError: the file size is not a multiple of 16 bytes (a truncated download).
    """
    path = Path(path)
    size = path.stat().st_size
    if size % 16:
        raise ValueError(f"{path}: {size} bytes is not a multiple of 16 (4 float32 per "
                         "point); the file is truncated or not a KITTI velodyne scan")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def velo_to_image_matrix(calib: dict[str, np.ndarray]) -> np.ndarray:
    """``[3, 4]`` matrix ``P2 · R0_rect · Tr_velo_to_cam`` (IJRR 2013, Eq. 7)."""
    rect = np.eye(4)
    rect[:3, :3] = calib["R0_rect"]
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :] = calib["Tr_velo_to_cam"]
    return calib["P2"] @ rect @ velo_to_cam


def project_velo_to_image(points: np.ndarray, calib: dict[str, np.ndarray]
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project Velodyne points into camera 2.

    Args:
        points: ``[N, 3+]`` x, y, z (further columns such as reflectance are ignored).
        calib: as returned by ``read_calib``.

    Returns:
        ``(u, v, z)``, each ``[N]`` float64: continuous pixel coordinates and the depth
        along camera 2's optical axis. ``u, v`` are meaningless where ``z <= 0`` (behind
        the camera); callers filter on ``z``.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be [N, 3+], got {points.shape}")
    homogeneous = np.hstack([points[:, :3], np.ones((len(points), 1))])  # [N, 4]
    projected = homogeneous @ velo_to_image_matrix(calib).T  # [N, 3]
    z = projected[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = projected[:, 0] / z, projected[:, 1] / z
    return u, v, z


def lidar_to_depth(points: np.ndarray, calib: dict[str, np.ndarray],
                   image_shape: tuple[int, ...]) -> np.ndarray:
    """Sparse depth map of the points that land in the image (the KITTI depth GT recipe).

    Pixel centres are at integer coordinates (KITTI's calibration convention), so a point
    at ``(u, v)`` falls in pixel ``(floor(u + 0.5), floor(v + 0.5))``. Points with
    ``z <= 0`` or outside the image are dropped; where several land in one pixel the
    nearest wins.

    Args:
        points: ``[N, 3+]`` Velodyne points.
        calib: as returned by ``read_calib``.
        image_shape: ``(H, W, ...)`` of the camera-2 image.

    Returns:
        ``[H, W]`` float32 metres, 0 where no point landed.
    """
    height, width = image_shape[:2]
    u, v, z = project_velo_to_image(points, calib)
    in_front = z > 0
    col = np.floor(u[in_front] + 0.5)
    row = np.floor(v[in_front] + 0.5)
    z = z[in_front]
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    nearest = np.full((height, width), np.inf)
    # minimum.at is unbuffered, so repeated pixels keep their smallest depth.
    np.minimum.at(nearest, (row[inside].astype(np.intp), col[inside].astype(np.intp)),
                  z[inside])
    return np.where(np.isfinite(nearest), nearest, 0.0).astype(np.float32)
