"""Image files of the real datasets: 8-bit RGB, 16-bit KITTI depth PNGs, 8-bit label PNGs;
and :func:`tensor_to_image`, the one way a network input becomes a picture again.

Files are read as bytes and decoded with ``cv2.imdecode`` (the same decoder as
``cv2.imread``), so a missing file and an undecodable one give different, clear errors
and non-ASCII paths work on every platform. Nothing assumes an image size: KITTI itself
mixes 1224x370 and 1242x375 frames.
"""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

#: KITTI depth PNGs store ``round(metres * 256)`` as uint16 (Uhrig et al., 3DV 2017,
#: devkit ``depth_read``); 0 means "no measurement".
DEPTH_PNG_SCALE = 256.0


def _decode(path: str | os.PathLike, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file {path} does not exist")
    buffer = np.fromfile(path, dtype=np.uint8)
    image = cv2.imdecode(buffer, flags) if buffer.size else None
    if image is None:
        raise ValueError(f"{path}: not a readable image (OpenCV could not decode it)")
    return image


def _encode(path: str | os.PathLike, image: np.ndarray, params: tuple = ()) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, encoded = cv2.imencode(path.suffix or ".png", image, list(params))
    if not ok:
        raise ValueError(f"{path}: OpenCV could not encode an image with suffix {path.suffix!r}")
    encoded.tofile(path)
    return path


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image as ``[H, W, 3]`` uint8 RGB (grey images are expanded).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not a decodable image.
    """
    bgr = _decode(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_image(path: str | os.PathLike, image: np.ndarray, jpeg_quality: int = 95) -> Path:
    """Write an ``[H, W, 3]`` uint8 RGB image; the suffix picks the format (.png, .jpg).

    Parent folders are created. ``jpeg_quality`` applies to .jpg only.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{path}: expected an [H, W, 3] uint8 RGB image, got "
                         f"{image.shape} {image.dtype}")
    params = (cv2.IMWRITE_JPEG_QUALITY, jpeg_quality) if Path(path).suffix.lower() in (
        ".jpg", ".jpeg") else ()
    return _encode(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR), params)


def tensor_to_image(tensor, value_range: tuple[float, float] = (0.0, 1.0), mean=None, std=None) -> np.ndarray:
    """A ``[3, H, W]`` RGB image (tensor or array) → ``[H, W, 3]`` uint8, for pictures.

    The inverse of each chapter's input scaling: ``value_range`` is what black and white are
    in ``tensor``, (0, 1) for detection, tracking and distance (``uint8 / 255``), (-1, 1) for
    segmentation (``data.segmentation.scale_image``, §3.1.1), (0, 255) for SiamRPN's crops.
    ``mean`` and ``std`` (per channel, in the units of ``value_range``) first undo a
    normalisation ``(x - mean) / std``, such as ImageNet's in ``data.depth.normalize_image``.
    Values outside the range are clamped and levels rounded to the nearest integer, so
    ``uint8 → float → uint8`` gives back the same pixels.

    Raises:
        ValueError: not a ``[3, H, W]`` image, or an empty ``value_range``.
    """
    x = np.asarray(tensor.detach().cpu() if hasattr(tensor, "detach") else tensor)
    if x.ndim != 3 or x.shape[0] != 3:
        raise ValueError(f"tensor_to_image: expected a [3, H, W] image, got shape {tuple(x.shape)}")
    lo, hi = value_range
    if not hi > lo:
        raise ValueError(f"tensor_to_image: value_range {value_range} must go from black up to white")
    x = x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float32)
    if std is not None:
        x = x * np.asarray(std, x.dtype).reshape(3, 1, 1)
    if mean is not None:
        x = x + np.asarray(mean, x.dtype).reshape(3, 1, 1)
    levels = (x - lo) * (255 / (hi - lo))  # exactly x * 255 for (0, 1) and (x + 1) * 127.5 for (-1, 1)
    return np.ascontiguousarray(np.clip(levels, 0, 255).round().astype(np.uint8).transpose(1, 2, 0))  # H, W, 3


def read_depth_png(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI 16-bit depth PNG as ``[H, W]`` float32 metres, 0 = no measurement.

    Raises:
        ValueError: the PNG is not single-channel 16-bit (e.g. a colour-mapped preview).
    """
    raw = _decode(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f"{path}: a KITTI depth PNG is single-channel 16-bit, got "
                         f"{raw.dtype} with shape {raw.shape}")
    return raw.astype(np.float32) / DEPTH_PNG_SCALE


def write_depth_png(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write ``[H, W]`` metres as a KITTI depth PNG: ``round(d * 256)``, clipped to 65535.

    NaN, infinite, negative and zero depths are written as 0 ("no measurement"). The round trip
    error is at most 1/512 m for 1/512 <= d <= 255.99 m; a positive depth under 1/512 m
    becomes 0 and anything beyond 65535/256 m saturates.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"{path}: expected an [H, W] depth map, got shape {depth.shape}")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    raw = np.clip(np.round(depth * DEPTH_PNG_SCALE), 0, 65535).astype(np.uint16)
    return _encode(path, raw)


def read_label_png(path: str | os.PathLike) -> np.ndarray:
    """Read a single-channel 8-bit label PNG (class indices) as ``[H, W]`` uint8.

    Raises:
        ValueError: the PNG has colour channels or is not 8-bit (a colour-coded label
            image must first be converted to indices).
    """
    raw = _decode(path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint8 or raw.ndim != 2:
        raise ValueError(f"{path}: a label PNG is single-channel 8-bit class indices, got "
                         f"{raw.dtype} with shape {raw.shape}")
    return raw


def write_label_png(path: str | os.PathLike, label: np.ndarray) -> Path:
    """Write ``[H, W]`` uint8 class indices as a lossless single-channel PNG."""
    label = np.asarray(label)
    if label.ndim != 2 or label.dtype != np.uint8:
        raise ValueError(f"{path}: expected [H, W] uint8 class indices, got "
                         f"{label.shape} {label.dtype}")
    if Path(path).suffix.lower() != ".png":
        raise ValueError(f"{path}: label maps must be PNG, a lossy format would change classes")
    return _encode(path, label)
