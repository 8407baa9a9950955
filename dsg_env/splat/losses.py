"""Rendering losses for optimising the Gaussian map: L1, SSIM (D-SSIM) and depth L1 on valid pixels.

The paper optimises "through differentiable rendering using the captured RGB images" without
weights; the defaults follow 3DGS (Kerbl et al. 2023: ``(1 - 0.2) L1 + 0.2 (1 - SSIM)``) plus a
SplaTAM-style depth L1 on pixels with valid (> 0) depth.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from dsg_env.splat.ssim import SSIMTarget, ssim

__all__ = ["LossConfig", "depth_l1_loss", "l1_loss", "rendering_loss", "ssim_loss"]


@dataclass
class LossConfig:
    """Weights of :func:`rendering_loss`.

    Attributes:
        lambda_dssim: weight of ``1 - SSIM`` in the colour term; L1 gets ``1 - lambda_dssim`` (3DGS).
        depth_weight: weight of the depth L1 term (0 disables it).
    """

    lambda_dssim: float = 0.2
    depth_weight: float = 1.0


def _masked_mean(x: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of ``x [..., H, W, C]`` over mask pixels ``[..., H, W]`` (0 with zero gradient if empty)."""
    if mask is None:
        return x.mean()
    m = mask.to(x.dtype)[..., None].expand_as(x)
    return (x * m).sum() / m.sum().clamp(min=1.0)


def l1_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean absolute error over (masked) pixels and channels.

    Args:
        pred: ``[..., H, W, C]``.
        target: same shape.
        mask: optional ``[..., H, W]`` pixel mask.

    Returns:
        Scalar loss.
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    return _masked_mean((pred - target).abs(), mask)


def ssim_loss(pred: Tensor, target: Tensor | SSIMTarget, mask: Tensor | None = None) -> Tensor:
    """``1 - SSIM`` (mean over batch), with the masked per-channel SSIM of :func:`ssim`.

    Args:
        pred: ``[..., H, W, C]``.
        target: same shape, or its :func:`~dsg_env.splat.ssim.ssim_target` (precomputed once per image).
        mask: optional ``[..., H, W]`` pixel mask.

    Returns:
        Scalar loss.
    """
    return 1.0 - ssim(pred, target, mask=mask).mean()


def depth_l1_loss(pred: Tensor, target: Tensor, valid: Tensor | None = None) -> Tensor:
    """Mean absolute depth error on valid pixels (default: ``target > 0``, the project's invalid = 0).

    Args:
        pred: ``[..., H, W]`` or ``[..., H, W, 1]`` rendered depth.
        target: same shape, measured depth (0 where invalid).
        valid: optional bool mask of the same shape; ANDed with ``target > 0``.

    Returns:
        Scalar loss (0 when no pixel is valid).
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred and target shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    ok = target > 0
    if valid is not None:
        ok = ok & valid.bool()
    m = ok.to(pred.dtype)
    return ((pred - target).abs() * m).sum() / m.sum().clamp(min=1.0)


def rendering_loss(
    rgb: Tensor,
    gt_rgb: Tensor,
    depth: Tensor | None = None,
    gt_depth: Tensor | None = None,
    mask: Tensor | None = None,
    config: LossConfig | None = None,
) -> tuple[Tensor, dict[str, float]]:
    """Weighted mapping loss ``(1-l) L1 + l (1 - SSIM) + w_d L1_depth``.

    Args:
        rgb: ``[..., H, W, 3]`` render.
        gt_rgb: ``[..., H, W, 3]`` observation.
        depth: optional ``[..., H, W, 1]`` rendered depth.
        gt_depth: optional ``[..., H, W, 1]`` measured depth (0 invalid).
        mask: optional ``[..., H, W]`` pixel mask for the colour terms.
        config: weights.

    Returns:
        ``(total, parts)`` with the float value of each term.
    """
    cfg = config or LossConfig()
    l1 = l1_loss(rgb, gt_rgb, mask)
    ds = ssim_loss(rgb, gt_rgb, mask)
    total = (1.0 - cfg.lambda_dssim) * l1 + cfg.lambda_dssim * ds
    parts = {"l1": float(l1.detach()), "dssim": float(ds.detach())}
    if depth is not None and gt_depth is not None and cfg.depth_weight > 0:
        dl = depth_l1_loss(depth, gt_depth, None if mask is None else mask[..., None].expand_as(depth))
        total = total + cfg.depth_weight * dl
        parts["depth_l1"] = float(dl.detach())
    parts["total"] = float(total.detach())
    return total, parts
