"""Masked, per-channel, differentiable SSIM with an 11x11 Gaussian window (sigma 1.5).

Matches ``skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=R)``: same window (radius ``int(3.5 sigma + 0.5)``),
same constants, same symmetric ("reflect" in scipy) border handling, so the SSIM map agrees
everywhere; skimage's mean crops a 5-pixel border, which a ``mask`` of the interior reproduces.
Images are channels-last, like renders: ``[..., H, W, C]``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["gaussian_window_1d", "ssim", "ssim_map"]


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


def ssim_map(
    img1: Tensor,
    img2: Tensor,
    sigma: float = 1.5,
    data_range: float = 1.0,
    k1: float = 0.01,
    k2: float = 0.03,
) -> Tensor:
    """Per-pixel, per-channel SSIM (Wang et al. 2004) with a Gaussian window.

    Args:
        img1: ``[..., H, W, C]`` image.
        img2: same shape as ``img1``.
        sigma: Gaussian window standard deviation (11 taps at 1.5).
        data_range: value range of the images (1 for [0, 1] floats).
        k1: luminance constant factor.
        k2: contrast constant factor.

    Returns:
        ``[..., H, W, C]`` SSIM map, differentiable w.r.t. both images.
    """
    if img1.shape != img2.shape:
        raise ValueError(f"img1 and img2 must have the same shape, got {tuple(img1.shape)} vs {tuple(img2.shape)}")
    if img1.dim() < 3:
        raise ValueError(f"images must be [..., H, W, C], got {tuple(img1.shape)}")
    w = gaussian_window_1d(sigma, dtype=img1.dtype).to(img1.device)
    r = (w.numel() - 1) // 2
    H, W, C = img1.shape[-3:]
    if H <= r or W <= r:
        raise ValueError(f"images must be larger than the window radius {r}, got H={H}, W={W}")
    lead = img1.shape[:-3]
    # contiguous planes: the products below then run on dense memory, not on a render's strided channels
    x = img1.reshape(-1, H, W, C).permute(0, 3, 1, 2).contiguous()
    y = img2.to(img1.dtype).reshape(-1, H, W, C).permute(0, 3, 1, 2).contiguous()
    stack = _blur(torch.cat([x, y, x * x, y * y, x * y], dim=1), w)
    mu_x, mu_y, xx, yy, xy = stack.split(C, dim=1)
    vx, vy, vxy = xx - mu_x * mu_x, yy - mu_y * mu_y, xy - mu_x * mu_y
    c1, c2 = (k1 * data_range) ** 2, (k2 * data_range) ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * vxy + c2)) / ((mu_x * mu_x + mu_y * mu_y + c1) * (vx + vy + c2))
    return s.permute(0, 2, 3, 1).reshape(*lead, H, W, C)


def ssim(
    img1: Tensor,
    img2: Tensor,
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
        img2: same shape as ``img1``.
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
