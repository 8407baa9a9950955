"""The optimal-viewpoint loss: L_frustum + alpha * L_vis (paper Eqs. 7-13)."""

from __future__ import annotations

import torch
from torch import Tensor

from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.splat import rasterization

__all__ = ["frustum_loss", "optimal_view_loss", "semantic_render", "visibility_loss", "visibility_scores"]


def visibility_scores(points: Tensor, viewmat: Tensor, K: Tensor, width: int, height: int, delta: float) -> Tensor:
    """``s_k`` of Eq. 11 for ``[P, 3]`` world points under a world-to-camera ``viewmat``.

    Points behind the camera get a score driven to 0 by an extra sigmoid of their depth, so the
    loss is defined (and pushes them in front) everywhere.
    """
    pc = points @ viewmat[:3, :3].T + viewmat[:3, 3]  # Eq. 8: p^c = R p + t
    z = pc[:, 2]
    zs = torch.where(z > 1e-2, z, torch.full_like(z, 1e-2))
    u = K[0, 0] * pc[:, 0] / zs + K[0, 2]  # Eq. 9
    v = K[1, 1] * pc[:, 1] / zs + K[1, 2]
    un = 2 * u / width - 1  # Eq. 10
    vn = 2 * v / height - 1
    s = torch.sigmoid((1 - un**2) / delta) * torch.sigmoid((1 - vn**2) / delta)  # Eq. 11
    return s * torch.sigmoid((z - 0.05) / 0.02)


def frustum_loss(objects_points: list[Tensor], viewmat: Tensor, K: Tensor, width: int, height: int,
                 delta: float) -> Tensor:
    """Eq. 12: ``sum_i (1 - mean_{k in P_i} s_k)^2`` over the uncertain objects."""
    total = viewmat.new_zeros(())
    for pts in objects_points:
        total = total + (1 - visibility_scores(pts, viewmat, K, width, height, delta).mean()) ** 2  # Eq. 12
    return total


def semantic_render(store: GaussianStore, target: Tensor, viewmat: Tensor, K: Tensor, width: int,
                    height: int, backend: str = "auto") -> Tensor:
    """``I_hat``: uncertain objects' Gaussians white, all others black, ``[H, W]`` in [0, 1]."""
    white = target.to(torch.float32)[:, None]
    img, _, _ = rasterization(store.means, store.quats, store.scales, store.opacities, white, viewmat[None],
                              K[None], width, height, backend=backend)
    return img[0, ..., 0]


def visibility_loss(store: GaussianStore, target: Tensor, viewmat: Tensor, K: Tensor, width: int, height: int,
                    backend: str = "auto") -> tuple[Tensor, Tensor]:
    """Eq. 13: ``L_vis = -1/(HW) sum I_hat``; returns ``(loss, I_hat)``."""
    img = semantic_render(store, target, viewmat, K, width, height, backend)
    return -img.mean(), img  # Eq. 13


def optimal_view_loss(store: GaussianStore, target: Tensor, objects_points: list[Tensor], viewmat: Tensor,
                      K: Tensor, width: int, height: int, alpha: float, delta: float,
                      K_vis: Tensor | None = None, vis_size: tuple[int, int] | None = None,
                      backend: str = "auto") -> tuple[Tensor, dict]:
    """Eq. 7 objective ``L_frustum + alpha L_vis`` at one virtual pose.

    Args:
        store: the map's Gaussians.
        target: ``[N]`` bool, Gaussians of the uncertain objects.
        objects_points: per uncertain object, ``[P_i, 3]`` Gaussian means.
        viewmat: ``[4, 4]`` world-to-camera (differentiable).
        K, width, height: the camera used by L_frustum.
        alpha, delta: Eq. 7 weight and Eq. 11 temperature.
        K_vis, vis_size: optional smaller camera for the L_vis render (same field of view).
    """
    lf = frustum_loss(objects_points, viewmat, K, width, height, delta)
    Kv = K if K_vis is None else K_vis
    wv, hv = (width, height) if vis_size is None else vis_size
    lv, img = visibility_loss(store, target, viewmat, Kv, wv, hv, backend)
    return lf + alpha * lv, {"frustum": float(lf.detach()), "vis": float(lv.detach()), "image": img.detach()}
