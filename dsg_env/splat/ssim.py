"""Masked, per-channel, differentiable SSIM with an 11x11 Gaussian window (sigma 1.5).

Matches ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=R)``: same window (radius ``int(3.5 sigma + 0.5)``),
same constants, same symmetric ("reflect" in scipy) border handling, so the SSIM map agrees
everywhere; skimage's mean crops a 5-pixel border, which a ``mask`` of the interior reproduces.
Images are channels-last, like renders: ``[..., H, W, C]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SSIMTarget", "gaussian_window_1d", "ssim", "ssim_map", "ssim_target"]


def gaussian_window_1d(sigma: float = 1.5, truncate: float = 3.5, dtype=torch.float32) -> Tensor:
    """Normalised 1D Gaussian taps of radius ``int(truncate * sigma + 0.5)`` (scipy's rule; 11 taps at 1.5)."""
    r = int(truncate * sigma + 0.5)
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return (w / w.sum()).to(dtype)


def _pad_symmetric(x: Tensor, r: int) -> Tensor:
    """Pad the last two dims by ``r`` repeating the edge sample (``d c b a | a b c d | d c b a``)."""
    x = torch.cat([x[..., :r, :].flip(-2), x, x[..., -r:, :].flip(-2)], dim=-2)
    return torch.cat([x[..., :r].flip(-1), x, x[..., -r:].flip(-1)], dim=-1)


def _blur(x: Tensor, w: Tensor) -> Tensor:
    """Separable Gaussian filter of ``x [B, C, H, W]`` with symmetric borders."""
    r = (w.numel() - 1) // 2
    ch = x.shape[1]
    x = _pad_symmetric(x, r)
    x = F.conv2d(x, w.view(1, 1, 1, -1).expand(ch, 1, 1, -1), groups=ch)
    return F.conv2d(x, w.view(1, 1, -1, 1).expand(ch, 1, -1, 1), groups=ch)


@dataclass(frozen=True)
class SSIMTarget:
    """The terms of :func:`ssim_map` that depend on ``img2`` alone, for an image fitted over many iterations.

    Built by :func:`ssim_target`; passing it as ``img2`` blurs 3 of the 5 statistics per call (the
    grouped convolution filters each channel on its own, so the SSIM map is the same floats).

    Attributes:
        shape: ``img2``'s shape ``[..., H, W, C]``.
        y: ``[B, C, H, W]`` the image's planes.
        mu: ``[B, C, H, W]`` its blurred mean ``mu_y``.
        mu_sq: ``mu_y * mu_y``.
        var: ``blur(y * y) - mu_y * mu_y``.
        sigma: the window's standard deviation.
    """

    shape: torch.Size
    y: Tensor
    mu: Tensor
    mu_sq: Tensor
    var: Tensor
    sigma: float


def _planes(img: Tensor) -> Tensor:
    """``[..., H, W, C]`` -> contiguous ``[B, C, H, W]`` planes (the products then run on dense memory)."""
    H, W, C = img.shape[-3:]
    return img.reshape(-1, H, W, C).permute(0, 3, 1, 2).contiguous()


def _window(sigma: float, img: Tensor) -> tuple[Tensor, int]:
    w = gaussian_window_1d(sigma, dtype=img.dtype).to(img.device)
    r = (w.numel() - 1) // 2
    H, W = img.shape[-3:-1]
    if H <= r or W <= r:
        raise ValueError(f"images must be larger than the window radius {r}, got H={H}, W={W}")
    return w, r


def ssim_target(img2: Tensor, sigma: float = 1.5, dtype: torch.dtype | None = None) -> SSIMTarget:
    """Precompute the ``img2`` terms of :func:`ssim_map` (no gradient flows to ``img2`` through them).

    Args:
        img2: ``[..., H, W, C]`` image (the fitting target).
        sigma: Gaussian window standard deviation.
        dtype: the dtype of the images it will be compared with (default ``img2``'s).

    Returns:
        An :class:`SSIMTarget` to pass as ``img2`` of :func:`ssim_map`, :func:`ssim` or ``ssim_loss``.
    """
    if img2.dim() < 3:
        raise ValueError(f"images must be [..., H, W, C], got {tuple(img2.shape)}")
    img2 = img2.detach().to(dtype or img2.dtype)
    w, _ = _window(sigma, img2)
    C = img2.shape[-1]
    y = _planes(img2)
    mu, yy = _blur(torch.cat([y, y * y], dim=1), w).split(C, dim=1)
    mu_sq = mu * mu
    return SSIMTarget(shape=img2.shape, y=y, mu=mu, mu_sq=mu_sq, var=yy - mu_sq, sigma=float(sigma))


def ssim_map(
    img1: Tensor,
    img2: Tensor | SSIMTarget,
    sigma: float = 1.5,
    data_range: float = 1.0,
    k1: float = 0.01,
    k2: float = 0.03,
) -> Tensor:
    """Per-pixel, per-channel SSIM (Wang et al. 2004) with a Gaussian window.

    Args:
        img1: ``[..., H, W, C]`` image.
        img2: same shape as ``img1``, or its :func:`ssim_target` (built with the same ``sigma``).
        sigma: Gaussian window standard deviation (11 taps at 1.5).
        data_range: value range of the images (1 for [0, 1] floats).
        k1: luminance constant factor.
        k2: contrast constant factor.

    Returns:
        ``[..., H, W, C]`` SSIM map, differentiable w.r.t. both images (``img1`` only with a target).
    """
    pre = img2 if isinstance(img2, SSIMTarget) else None
    shape2 = pre.shape if pre is not None else img2.shape
    if img1.shape != shape2:
        raise ValueError(f"img1 and img2 must have the same shape, got {tuple(img1.shape)} vs {tuple(shape2)}")
    if img1.dim() < 3:
        raise ValueError(f"images must be [..., H, W, C], got {tuple(img1.shape)}")
    if pre is not None and pre.sigma != float(sigma):
        raise ValueError(f"the SSIM target was built with sigma={pre.sigma}, ssim_map got sigma={sigma}")
    w, _ = _window(sigma, img1)
    H, W, C = img1.shape[-3:]
    lead = img1.shape[:-3]
    x = _planes(img1)
    if pre is None:
        y = _planes(img2.to(img1.dtype))
        stack = _blur(torch.cat([x, y, x * x, y * y, x * y], dim=1), w)
        mu_x, mu_y, xx, yy, xy = stack.split(C, dim=1)
        mu_y_sq = mu_y * mu_y
        vy = yy - mu_y_sq
    else:
        if pre.y.dtype != img1.dtype:
            raise ValueError(f"the SSIM target has dtype {pre.y.dtype}, img1 {img1.dtype}")
        mu_x, xx, xy = _blur(torch.cat([x, x * x, x * pre.y], dim=1), w).split(C, dim=1)
        mu_y, mu_y_sq, vy = pre.mu, pre.mu_sq, pre.var
    vx, vxy = xx - mu_x * mu_x, xy - mu_x * mu_y
    c1, c2 = (k1 * data_range) ** 2, (k2 * data_range) ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * vxy + c2)) / ((mu_x * mu_x + mu_y_sq + c1) * (vx + vy + c2))
    return s.permute(0, 2, 3, 1).reshape(*lead, H, W, C)


def ssim(
    img1: Tensor,
    img2: Tensor | SSIMTarget,
    mask: Tensor | None = None,
    per_channel: bool = False,
    sigma: float = 1.5,
    data_range: float = 1.0,
) -> Tensor:
    """Mean SSIM over the (masked) pixels, per channel, then averaged over channels.

    With an object mask and RGB images this is the paper's change score
    ``lambda_j = 1/3 sum_{c in RGB} SSIM(m^(c), I(m)^(c))`` (Eq. for lambda_j, Sec. III-B): the SSIM
    map is computed on the full images (so the window sees the context) and averaged over mask
    pixels. An empty mask gives NaN (the object is not visible).

    Args:
        img1: ``[..., H, W, C]`` image.
        img2: same shape as ``img1``, or its :func:`ssim_target`.
        mask: optional ``[..., H, W]`` bool or float weights (broadcast over leading dims).
        per_channel: return ``[..., C]`` instead of the channel mean.
        sigma: Gaussian window standard deviation.
        data_range: value range of the images.

    Returns:
        ``[...]`` (or ``[..., C]`` with ``per_channel``) SSIM values, differentiable.
    """
    s = ssim_map(img1, img2, sigma=sigma, data_range=data_range)
    if mask is None:
        per = s.mean(dim=(-3, -2))
    else:
        m = mask.to(s.dtype)
        if m.shape[-2:] != s.shape[-3:-1]:
            raise ValueError(f"mask must be [..., H, W] = [..., {s.shape[-3]}, {s.shape[-2]}], got {tuple(mask.shape)}")
        m = m[..., None]
        den = m.sum(dim=(-3, -2))
        per = (s * m).sum(dim=(-3, -2)) / torch.where(den > 0, den, torch.full_like(den, math.nan))
    return per if per_channel else per.mean(-1)
