"""Gaussian tensors and differentiable rasterizers (numba CPU kernels, torch reference, gsplat on CUDA).

Public API: :func:`rasterization` (gsplat-shaped), :func:`ssim` / :func:`ssim_map` (masked,
per-channel), the mapping losses, and SE(3) pose increments (:func:`se3_exp`,
:func:`apply_pose_delta`) for optimising a camera through the renderer.
"""

from dsg_env.splat.losses import LossConfig, depth_l1_loss, l1_loss, rendering_loss, ssim_loss
from dsg_env.splat.pose import apply_pose_delta, se3_exp, se3_hat
from dsg_env.splat.rasterize import BACKENDS, RENDER_MODES, drawn, rasterization, resolve_backend
from dsg_env.splat.ssim import ssim, ssim_map

__all__ = [
    "BACKENDS",
    "LossConfig",
    "RENDER_MODES",
    "apply_pose_delta",
    "depth_l1_loss",
    "l1_loss",
    "drawn",
    "rasterization",
    "rendering_loss",
    "resolve_backend",
    "se3_exp",
    "se3_hat",
    "ssim",
    "ssim_loss",
    "ssim_map",
]
