"""Segmentation metrics: the confusion matrix and intersection over union (thesis §3.2.1,
Eq. 3.36, Table 3.1), per image or streamed over a dataset.

``IoU_c = TP_c / (TP_c + FP_c + FN_c)`` from the ``K × K`` confusion matrix (rows: ground
truth, columns: prediction). Pixels whose ground truth is ``ignore_index`` count nowhere,
whatever was predicted there. A class absent from both the prediction and the ground truth
has no IoU (NaN) and is left out of the mean, as in the Cityscapes and torchmetrics
conventions, so a frame without traffic signs is not scored on signs.
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["StreamingConfusion", "confusion_matrix", "iou_from_confusion", "iou_per_class", "mean_iou",
           "pixel_accuracy"]


def _as_numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def confusion_matrix(pred, target, num_classes: int, ignore_index: int | None = 255) -> np.ndarray:
    """Counts of (true class, predicted class) pixel pairs.

    Args:
        pred: Integer label map of any shape (numpy or torch), values in ``[0, num_classes)``.
        target: Integer label map of the same shape, values in ``[0, num_classes)`` or
            ``ignore_index``.
        num_classes: ``K``.
        ignore_index: Ground-truth value to leave out; ``None`` for none.

    Returns:
        ``[K, K]`` int64, ``[true, predicted]``.

    Raises:
        ValueError: Shapes differ, non-integer maps, or a label outside the classes.
    """
    pred, target = _as_numpy(pred), _as_numpy(target)
    if pred.shape != target.shape:
        raise ValueError(f"pred {pred.shape} and target {target.shape} differ in shape")
    for name, a in (("pred", pred), ("target", target)):
        if not (np.issubdtype(a.dtype, np.integer) or a.dtype == bool):
            raise ValueError(f"{name} must be an integer label map, got dtype {a.dtype}")
    pred, target = pred.reshape(-1).astype(np.int64), target.reshape(-1).astype(np.int64)
    if ignore_index is not None:
        keep = target != ignore_index
        pred, target = pred[keep], target[keep]
    for name, a in (("target", target), ("pred", pred)):
        bad = (a < 0) | (a >= num_classes)
        if bad.any():
            raise ValueError(f"{name} holds {np.unique(a[bad])[:5].tolist()}, outside classes 0-{num_classes - 1}"
                             + (f" and ignore {ignore_index}" if name == "target" and ignore_index is not None else ""))
    return np.bincount(target * num_classes + pred, minlength=num_classes ** 2).reshape(num_classes, num_classes)


def iou_from_confusion(matrix: np.ndarray) -> np.ndarray:
    """Eq. 3.36 per class from a ``[K, K]`` confusion matrix; NaN where ``TP + FP + FN = 0``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    tp = np.diag(matrix)
    union = matrix.sum(0) + matrix.sum(1) - tp  # TP + FP + FN
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def iou_per_class(pred, target, num_classes: int, ignore_index: int | None = 255) -> np.ndarray:
    """``[K]`` float64 IoU of each class (Eq. 3.36); NaN for a class absent from both maps."""
    return iou_from_confusion(confusion_matrix(pred, target, num_classes, ignore_index))


def _nanmean(values: np.ndarray) -> float:
    values = values[~np.isnan(values)]
    return float(values.mean()) if values.size else float("nan")


def mean_iou(pred, target, num_classes: int, ignore_index: int | None = 255) -> float:
    """Mean over classes present in the prediction or the ground truth of Eq. 3.36's IoU."""
    return _nanmean(iou_per_class(pred, target, num_classes, ignore_index))


def pixel_accuracy(pred, target, num_classes: int, ignore_index: int | None = 255) -> float:
    """Share of non-ignored pixels labelled correctly."""
    matrix = confusion_matrix(pred, target, num_classes, ignore_index)
    return float(np.trace(matrix) / max(matrix.sum(), 1))


class StreamingConfusion:
    """A confusion matrix summed over batches, so a dataset's IoU needs no stored predictions.

    ``update(pred, target)`` per batch; ``iou_per_class()``, ``mean_iou()``,
    ``pixel_accuracy()`` at any time. Summing counts first and dividing once is the
    dataset-level IoU the thesis reports (not a mean of per-image IoUs).
    """

    def __init__(self, num_classes: int, ignore_index: int | None = 255) -> None:
        self.num_classes, self.ignore_index = num_classes, ignore_index
        self.matrix = np.zeros((num_classes, num_classes), dtype=np.int64)

    def update(self, pred, target) -> "StreamingConfusion":
        self.matrix += confusion_matrix(pred, target, self.num_classes, self.ignore_index)
        return self

    def reset(self) -> None:
        self.matrix[:] = 0

    def iou_per_class(self) -> np.ndarray:
        return iou_from_confusion(self.matrix)

    def mean_iou(self) -> float:
        return _nanmean(self.iou_per_class())

    def pixel_accuracy(self) -> float:
        return float(np.trace(self.matrix) / max(self.matrix.sum(), 1))
