"""Camera pose increments on SE(3): the variable optimised when searching a virtual viewpoint.

Convention: ``xi = (v, w)`` — translation part ``v`` first, rotation (axis-angle) ``w`` second —
and the increment is applied on the left of a world-to-camera viewmat, ``viewmat = exp(xi^) @
viewmat0``, i.e. it moves the camera in its own (OpenCV) frame. Everything is differentiable.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["apply_pose_delta", "se3_exp", "se3_hat"]


def se3_hat(xi: Tensor) -> Tensor:
    """The 4x4 twist matrix of ``xi``.

    Args:
        xi: ``[..., 6]`` twist ``(v, w)``.

    Returns:
        ``[..., 4, 4]`` matrix ``[[w^, v], [0, 0]]``.
    """
    if xi.shape[-1] != 6:
        raise ValueError(f"xi must have shape [..., 6], got {tuple(xi.shape)}")
    v, w = xi[..., :3], xi[..., 3:]
    z = torch.zeros_like(w[..., 0])
    wx, wy, wz = w.unbind(-1)
    rows = [
        torch.stack([z, -wz, wy, v[..., 0]], -1),
        torch.stack([wz, z, -wx, v[..., 1]], -1),
        torch.stack([-wy, wx, z, v[..., 2]], -1),
        torch.stack([z, z, z, z], -1),
    ]
    return torch.stack(rows, -2)


def se3_exp(xi: Tensor) -> Tensor:
    """Exponential map se(3) -> SE(3) (exact, via the matrix exponential of the twist).

    Args:
        xi: ``[6]`` or ``[..., 6]`` twist ``(v, w)``.

    Returns:
        ``[4, 4]`` or ``[..., 4, 4]`` rigid transform; differentiable w.r.t. ``xi``.
    """
    return torch.linalg.matrix_exp(se3_hat(xi))


def apply_pose_delta(viewmat: Tensor, xi: Tensor) -> Tensor:
    """Left-apply a twist increment to world-to-camera viewmat(s): ``exp(xi^) @ viewmat``.

    Args:
        viewmat: ``[4, 4]`` or ``[C, 4, 4]`` world-to-camera matrices.
        xi: ``[6]`` (shared) or ``[C, 6]`` increments.

    Returns:
        The perturbed viewmat(s), shape of ``viewmat`` broadcast with ``xi``.
    """
    if viewmat.shape[-2:] != (4, 4):
        raise ValueError(f"viewmat must have shape [..., 4, 4], got {tuple(viewmat.shape)}")
    return se3_exp(xi.to(viewmat.dtype)) @ viewmat
