"""Segmentation losses (thesis §2.3.2, §4.2.1): pixel-wise softmax cross-entropy for U-Net
and SegNet, the margin loss (Eq. 2.10) on capsule lengths per pixel, and a masked
reconstruction loss.

Every loss takes ``target [B, H, W]`` integer labels with ``ignore_index`` (255) pixels,
which contribute nothing; a label outside the classes raises a ``ValueError``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["check_target", "margin_loss", "pixel_cross_entropy", "reconstruction_loss"]


def check_target(target: torch.Tensor, num_classes: int, ignore_index: int = 255,
                 shape: torch.Size | None = None) -> torch.Tensor:
    """The ``[B, H, W]`` mask of pixels that count; a ``ValueError`` for labels outside
    ``[0, num_classes)`` other than ``ignore_index``, or a shape unlike ``shape``."""
    if shape is not None and target.shape != shape:
        raise ValueError(f"target {list(target.shape)} does not match the scores' [B, H, W] {list(shape)}")
    valid = target != ignore_index
    bad = valid & ((target < 0) | (target >= num_classes))
    if bad.any():
        raise ValueError(f"labels {torch.unique(target[bad])[:5].tolist()} are outside classes "
                         f"0-{num_classes - 1} (and ignore {ignore_index})")
    return valid


def pixel_cross_entropy(logits: torch.Tensor, target: torch.Tensor, ignore_index: int = 255) -> torch.Tensor:
    """Softmax cross-entropy per pixel, averaged over non-ignored pixels (§4.2.1).

    Args:
        logits: ``[B, K, H, W]``.
        target: ``[B, H, W]`` int64.
    """
    valid = check_target(target, logits.shape[1], ignore_index, logits.shape[:1] + logits.shape[2:])
    if not valid.any():
        return logits.sum() * 0.0  # no labelled pixel: a zero that keeps the graph
    return F.cross_entropy(logits, target, ignore_index=ignore_index)


def margin_loss(lengths: torch.Tensor, target: torch.Tensor, m_plus: float = 0.9, m_minus: float = 0.1,
                lam: float = 0.5, ignore_index: int = 255) -> torch.Tensor:
    """Eq. 2.10 at every pixel: ``T_c max(0, m+ - |v_c|)² + λ (1 - T_c) max(0, |v_c| - m-)²``,
    summed over classes ``c`` and averaged over non-ignored pixels.

    Args:
        lengths: ``[B, K, H, W]`` capsule lengths in [0, 1) (``CapsuleSegNet.forward``).
        target: ``[B, H, W]`` int64.
        m_plus, m_minus, lam: Eq. 2.10's margins and down-weighting (0.9, 0.1, 0.5, §2.3.2).
    """
    valid = check_target(target, lengths.shape[1], ignore_index, lengths.shape[:1] + lengths.shape[2:])
    onehot = F.one_hot(target.clamp(0, lengths.shape[1] - 1), lengths.shape[1]).permute(0, 3, 1, 2)  # [B, K, H, W]
    onehot = onehot.to(lengths.dtype)
    per_class = (onehot * F.relu(m_plus - lengths) ** 2
                 + lam * (1 - onehot) * F.relu(lengths - m_minus) ** 2)  # [B, K, H, W]
    per_pixel = per_class.sum(1)  # [B, H, W]
    return (per_pixel * valid).sum() / valid.sum().clamp(min=1)


def reconstruction_loss(reconstruction: torch.Tensor, image: torch.Tensor,
                        mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared error between a reconstruction and the input image, over ``mask`` pixels
    (SegCaps reconstructs the input from the capsules of the true class, masked by it).

    Args:
        reconstruction, image: ``[B, C, H, W]``.
        mask: ``[B, H, W]`` bool, or ``None`` for every pixel.
    """
    squared = ((reconstruction - image) ** 2).mean(1)  # [B, H, W]
    if mask is None:
        return squared.mean()
    return (squared * mask).sum() / mask.sum().clamp(min=1)
