"""Depth regression losses (thesis §2.2, Eq. 2.2–2.4) and DenseDepth's combination.

Every loss takes ``pred`` and ``target`` ``[B, 1, H, W]`` (or ``[B, H, W]``) and an optional
boolean ``mask`` of valid ground truth of the same shape, for sparse lidar depth: the
pixel losses average over valid pixels only. SSIM and the gradient loss compare
neighbourhoods, which a sparse target does not have: where the mask is False the target
is replaced by the (detached) prediction, so invalid pixels add no structure difference and
no gradient, and the maps are averaged over valid pixels. On dense ground truth (SynthRoad)
that is the plain loss. An all-invalid mask raises ``ValueError`` rather than returning NaN.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["berhu_loss", "densedepth_loss", "gaussian_window", "gradient_loss", "l1_loss",
           "l2_loss", "log_l1_loss", "ssim", "ssim_loss"]


def _prepare(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Shapes as ``[B, 1, H, W]``; the mask also excludes non-finite targets."""
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    if pred.ndim == 3:
        pred, target = pred[:, None], target[:, None]
        mask = None if mask is None else mask[:, None]
    valid = torch.isfinite(target)
    if mask is not None:
        if mask.shape != target.shape:
            raise ValueError(f"mask {tuple(mask.shape)} does not match target {tuple(target.shape)}")
        valid = valid & mask.bool()
    if not valid.any():
        raise ValueError("no valid ground-truth pixel: the mask is all False")
    return pred, torch.where(valid, target, torch.zeros_like(target)), valid


def _masked_mean(values: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    return (values * valid).sum() / valid.sum()


def l1_loss(pred, target, mask=None) -> torch.Tensor:
    """Mean absolute error over valid pixels (Eq. 2.2, as a mean)."""
    pred, target, valid = _prepare(pred, target, mask)
    return _masked_mean((pred - target).abs(), valid)


def l2_loss(pred, target, mask=None) -> torch.Tensor:
    """Mean squared error over valid pixels (Eq. 2.3, as a mean)."""
    pred, target, valid = _prepare(pred, target, mask)
    return _masked_mean((pred - target) ** 2, valid)


def berhu_loss(pred, target, mask=None, threshold: float = 0.2) -> torch.Tensor:
    """Reverse Huber (Laina et al. 2016): ``|e|`` for ``|e| <= c``, ``(e² + c²) / 2c`` above,
    with ``c = threshold · max|e|`` over the batch's valid pixels (detached)."""
    pred, target, valid = _prepare(pred, target, mask)
    error = (pred - target).abs()
    c = (threshold * error[valid].max().detach()).clamp_min(1e-12)
    return _masked_mean(torch.where(error <= c, error, (error ** 2 + c ** 2) / (2 * c)), valid)


def log_l1_loss(pred, target, mask=None, eps: float = 1e-3) -> torch.Tensor:
    """Mean ``|log d* - log d|`` over valid pixels: an L1 (Eq. 2.2) on log depth, so an error
    costs by its ratio, as abs_rel and δ score it. Depths are floored at ``eps``."""
    pred, target, valid = _prepare(pred, target, mask)
    error = (pred.clamp_min(eps).log() - target.clamp_min(eps).log()).abs()
    return _masked_mean(error, valid)


def gaussian_window(size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Normalised 2-D Gaussian ``[1, 1, size, size]`` (Wang et al. 2004: 11×11, σ = 1.5)."""
    coords = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-coords ** 2 / (2 * sigma ** 2))
    return (torch.outer(g, g) / g.sum() ** 2)[None, None]


def ssim(x: torch.Tensor, y: torch.Tensor, data_range: float = 1.0, window_size: int = 11,
         sigma: float = 1.5, k1: float = 0.01, k2: float = 0.03) -> torch.Tensor:
    """The SSIM map of Eq. 2.4 with Gaussian-weighted local statistics, ``[B, 1, H-10, W-10]``.

    Only windows inside the image ("valid" convolution), with population (not sample)
    variances: skimage's ``structural_similarity(gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False)`` gives the same map away from its border.
    ``c1 = (k1 L)²``, ``c2 = (k2 L)²`` with L = ``data_range``.
    """
    window = gaussian_window(window_size, sigma).to(x)

    def blur(t):
        return F.conv2d(t, window)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x ** 2
    var_y = blur(y * y) - mu_y ** 2
    cov = blur(x * y) - mu_x * mu_y
    c1, c2 = (k1 * data_range) ** 2, (k2 * data_range) ** 2
    return ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / ((mu_x ** 2 + mu_y ** 2 + c1) * (var_x + var_y + c2))


def ssim_loss(pred, target, mask=None, data_range: float = 1.0) -> torch.Tensor:
    """DenseDepth's structural term ``clamp((1 - SSIM) / 2, 0, 1)``, averaged over the
    windows centred on valid pixels (invalid target pixels take the detached prediction)."""
    pred, target, valid = _prepare(pred, target, mask)
    target = torch.where(valid, target, pred.detach())
    half = 5  # the 11×11 window's radius: the valid-convolution map starts this far in
    centre = valid[..., half:-half, half:-half]
    if not centre.any():
        raise ValueError("no valid pixel at least 5 pixels from the border for SSIM")
    loss = ((1 - ssim(pred, target, data_range)) / 2).clamp(0, 1)
    return _masked_mean(loss, centre)


def gradient_loss(pred, target, mask=None) -> torch.Tensor:
    """Mean L1 difference of horizontal and vertical finite differences (DenseDepth's edge term)."""
    pred, target, valid = _prepare(pred, target, mask)
    target = torch.where(valid, target, pred.detach())
    diff = pred - target
    dx = (diff[..., :, 1:] - diff[..., :, :-1]).abs()
    dy = (diff[..., 1:, :] - diff[..., :-1, :]).abs()
    valid_x = valid[..., :, 1:] & valid[..., :, :-1]
    valid_y = valid[..., 1:, :] & valid[..., :-1, :]
    if not (valid_x.any() or valid_y.any()):
        return pred.sum() * 0.0  # no two neighbouring valid pixels: the term is absent
    return ((dx * valid_x).sum() + (dy * valid_y).sum()) / (valid_x.sum() + valid_y.sum())


def densedepth_loss(pred, target, mask=None, max_depth: float = 80.0, l1_weight: float = 0.1
                    ) -> tuple[torch.Tensor, dict[str, float]]:
    """DenseDepth's loss ``λ L1 + L_grad + L_SSIM`` with λ = 0.1 (Alhashim & Wonka 2018, Eq. 1–4).

    Computed on ``depth / max_depth`` so the three terms have comparable scales (the paper
    uses normalised depth too); SSIM's dynamic range is then 1.

    Returns:
        ``(loss, {"l1", "grad", "ssim"})`` with the unweighted terms as floats.
    """
    pred, target = pred / max_depth, torch.where(torch.isfinite(target), target / max_depth, target)
    terms = {"l1": l1_loss(pred, target, mask), "grad": gradient_loss(pred, target, mask),
             "ssim": ssim_loss(pred, target, mask)}
    loss = l1_weight * terms["l1"] + terms["grad"] + terms["ssim"]
    if not math.isfinite(float(loss.detach())):
        raise FloatingPointError(f"non-finite depth loss: { {k: float(v) for k, v in terms.items()} }")
    return loss, {k: float(v.detach()) for k, v in terms.items()}
