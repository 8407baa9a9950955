"""Pure-PyTorch reference of the Gaussian rasterizer: simple, readable, differentiable by autograd.

It is the test oracle of the fast CPU backend (``_cpu.py``) and mirrors gsplat's
``_fully_fused_projection`` / ``_rasterize_to_pixels`` torch twins. The projection part
(:func:`project_gaussians`, :func:`pixel_bboxes`) is shared with the fast CPU backend, which only
replaces the compositing (:func:`rasterize_pairs`) with hand-written kernels.

Conventions: world-to-camera ``viewmats`` with OpenCV camera axes (x right, y down, z forward),
pixel ``(u, v)`` has its centre at ``(u + 0.5, v + 0.5)`` (gsplat), quaternions are ``wxyz``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "T_MIN",
    "Projection",
    "depth_order",
    "pixel_bboxes",
    "project_gaussians",
    "quat_scale_to_covar",
    "quat_to_rotmat",
    "rasterize_pairs",
]

ALPHA_MIN = 1.0 / 255.0  # a Gaussian with alpha below this is skipped at a pixel (gsplat ALPHA_THRESHOLD)
ALPHA_MAX = 0.99  # alpha clamp (3DGS / gsplat)
T_MIN = 1e-4  # early stop: compositing ends before transmittance would drop to this
EXTEND_MAX = 3.33  # footprint in standard deviations, at most (gsplat)


@dataclass
class Projection:
    """Per-camera 2D Gaussians, the output of :func:`project_gaussians`.

    Attributes:
        means2d: ``[C, N, 2]`` pixel coordinates of the projected means.
        conics: ``[C, N, 3]`` inverse 2D covariance ``(a, b, c)``: ``sigma = 0.5(a dx^2 + c dy^2) + b dx dy``.
        depths: ``[C, N]`` camera-frame z of the means.
        opacities: ``[C, N]`` opacities (broadcast over cameras).
        radii: ``[C, N, 2]`` int32 footprint half-extent in pixels (x, y), 0 where culled.
    """

    means2d: Tensor
    conics: Tensor
    depths: Tensor
    opacities: Tensor
    radii: Tensor


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices of wxyz quaternions (normalised here).

    Args:
        quats: ``[N, 4]`` wxyz quaternions.

    Returns:
        ``[N, 3, 3]`` rotations.
    """
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(q.shape[:-1] + (3, 3))
    return rot


def quat_scale_to_covar(quats: Tensor, scales: Tensor) -> Tensor:
    """3D covariances ``R S S^T R^T`` from (normalised) wxyz quaternions and scales.

    Args:
        quats: ``[N, 4]`` wxyz quaternions; normalised here.
        scales: ``[N, 3]`` activated (positive) scales.

    Returns:
        ``[N, 3, 3]`` covariances.
    """
    m = quat_to_rotmat(quats) * scales[..., None, :]
    return m @ m.transpose(-1, -2)


def project_gaussians(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    truncate: bool = True,
) -> Projection:
    """EWA projection of 3D Gaussians into C pinhole cameras (gsplat's ``persp_proj`` with clamping).

    Differentiable (autograd) w.r.t. means, quats, scales, opacities and viewmats. Culling (depth
    outside ``(near, far)``, non-positive 2D determinant, footprint off the image, opacity below
    1/255) only sets ``radii`` to 0; the culled entries of the other outputs stay finite.

    Args:
        means: ``[N, 3]`` world positions.
        quats: ``[N, 4]`` wxyz rotations (normalised here).
        scales: ``[N, 3]`` activated scales.
        opacities: ``[N]`` opacities in [0, 1].
        viewmats: ``[C, 4, 4]`` world-to-camera matrices.
        Ks: ``[C, 3, 3]`` intrinsics.
        width: image width W.
        height: image height H.
        near_plane: Gaussians with depth <= near are culled.
        far_plane: Gaussians with depth >= far are culled.
        eps2d: added to the 2D covariance diagonal (low-pass filter, gsplat ``eps2d``).
        truncate: False makes every depth-valid Gaussian cover the whole image (for exact gradient
            checks); True uses the opacity-aware 3-sigma footprint of gsplat.

    Returns:
        A :class:`Projection`.
    """
    C = viewmats.shape[0]
    R = viewmats[:, None, :3, :3]  # [C,1,3,3]
    t = viewmats[:, None, :3, 3]  # [C,1,3]
    means_c = (R @ means[None, :, :, None])[..., 0] + t  # [C,N,3]
    # camera-frame covariance R Rq S S^T Rq^T R^T = M M^T with M = R Rq S
    M = R @ (quat_to_rotmat(quats) * scales[:, None, :])[None]  # [C,N,3,3]

    tx, ty, tz = means_c.unbind(-1)
    depth_ok = (tz > near_plane) & (tz < far_plane)
    tz_safe = torch.where(depth_ok, tz, torch.ones_like(tz))  # keeps culled entries finite
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    # EWA Jacobian at the mean, x/z and y/z clamped to 1.3x the field of view (gsplat persp_proj).
    ux = torch.maximum(torch.minimum(tx / tz_safe, lim_x_pos), -lim_x_neg)
    uy = torch.maximum(torch.minimum(ty / tz_safe, lim_y_pos), -lim_y_neg)
    # rows of J M with the EWA Jacobian J = [[fx/z, 0, -fx ux/z], [0, fy/z, -fy uy/z]]
    jm0 = (fx / tz_safe)[..., None] * (M[..., 0, :] - ux[..., None] * M[..., 2, :])  # [C,N,3]
    jm1 = (fy / tz_safe)[..., None] * (M[..., 1, :] - uy[..., None] * M[..., 2, :])
    a = (jm0 * jm0).sum(-1) + eps2d  # 2D covariance J cov_c J^T + eps2d I
    b = (jm0 * jm1).sum(-1)
    c = (jm1 * jm1).sum(-1) + eps2d
    det = a * c - b * b
    det_safe = det.clamp(min=1e-10)
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], dim=-1)
    means2d = torch.stack([fx * tx / tz_safe + cx, fy * ty / tz_safe + cy], dim=-1)
    opac = opacities[None, :].expand(C, -1)

    with torch.no_grad():
        valid = depth_ok & (det > 0)
        if truncate:
            # opacity-aware extent: alpha >= 1/255 only inside sqrt(2 ln(255 o)) sigmas (gsplat)
            o = opac.clamp(min=ALPHA_MIN)
            extend = torch.sqrt(2.0 * torch.log(o / ALPHA_MIN)).clamp(max=EXTEND_MAX)
            valid = valid & (opac >= ALPHA_MIN)
            rx = torch.ceil(extend * torch.sqrt(a.clamp(min=0)))
            ry = torch.ceil(extend * torch.sqrt(c.clamp(min=0)))
            mx, my = means2d[..., 0], means2d[..., 1]
            inside = (mx + rx > 0) & (mx - rx < width) & (my + ry > 0) & (my - ry < height)
            valid = valid & inside & (rx > 0) & (ry > 0)
        else:
            rx = torch.full_like(a, float(width + height))
            ry = rx
        radii = torch.stack([rx, ry], dim=-1).clamp(max=2**30).to(torch.int32)
        radii = radii * valid[..., None]
    return Projection(means2d=means2d, conics=conics, depths=tz, opacities=opac, radii=radii)


def pixel_bboxes(means2d: Tensor, radii: Tensor, width: int, height: int) -> Tensor:
    """Pixel ranges whose centres lie inside each footprint ``mean +- radius``.

    Args:
        means2d: ``[C, N, 2]`` pixel coordinates.
        radii: ``[C, N, 2]`` int footprint half-extents, 0 where culled.
        width: image width.
        height: image height.

    Returns:
        ``[C, N, 4]`` int64 ``(x0, x1, y0, y1)``, half-open, clipped to the image; empty where culled.
    """
    with torch.no_grad():
        m = means2d.detach().double()
        r = radii.double()
        x0 = torch.ceil(m[..., 0] - r[..., 0] - 0.5).clamp(0, width)
        x1 = (torch.floor(m[..., 0] + r[..., 0] - 0.5) + 1).clamp(0, width)
        y0 = torch.ceil(m[..., 1] - r[..., 1] - 0.5).clamp(0, height)
        y1 = (torch.floor(m[..., 1] + r[..., 1] - 0.5) + 1).clamp(0, height)
        box = torch.stack([x0, x1, y0, y1], dim=-1).long()
        culled = (radii[..., 0] <= 0) | (radii[..., 1] <= 0)
        box[culled] = 0
    return box


def depth_order(depths: Tensor, radii: Tensor) -> list[Tensor]:
    """Per camera, the indices of the non-culled Gaussians sorted front to back (stable).

    Args:
        depths: ``[C, N]``.
        radii: ``[C, N, 2]``.

    Returns:
        C int64 tensors of Gaussian indices.
    """
    out = []
    with torch.no_grad():
        for c in range(depths.shape[0]):
            ids = torch.nonzero((radii[c, :, 0] > 0) & (radii[c, :, 1] > 0))[:, 0]
            order = torch.argsort(depths[c, ids].detach(), stable=True)
            out.append(ids[order])
    return out


def rasterize_pairs(
    proj: Projection,
    colors: Tensor,
    width: int,
    height: int,
    truncate: bool = True,
) -> tuple[Tensor, Tensor]:
    """Front-to-back alpha compositing over (pixel, Gaussian) pairs, by autograd.

    For each pixel, Gaussians in depth order: ``alpha = min(0.99, o exp(-sigma))``; skipped if
    ``alpha < 1/255``; compositing stops before the Gaussian that would bring the transmittance
    ``T`` to ``<= 1e-4``. ``truncate=False`` turns both truncations off.

    Args:
        proj: the projected Gaussians.
        colors: ``[C, N, K]`` per-camera features (RGB, extra channels, depth...).
        width: image width W.
        height: image height H.
        truncate: see above.

    Returns:
        ``(render [C, H, W, K], alphas [C, H, W, 1])`` without background.
    """
    C, N, K = colors.shape
    dev = colors.device
    box = pixel_bboxes(proj.means2d, proj.radii, width, height)
    orders = depth_order(proj.depths, proj.radii)
    renders, alphas = [], []
    for c in range(C):
        ids = orders[c]
        bx = box[c, ids]
        w_ = bx[:, 1] - bx[:, 0]
        h_ = bx[:, 3] - bx[:, 2]
        counts = w_ * h_
        # one row per (Gaussian, pixel inside its footprint box), Gaussians already front to back
        rank = torch.repeat_interleave(torch.arange(len(ids), device=dev), counts)
        starts = torch.cumsum(counts, 0) - counts
        local = torch.arange(int(counts.sum()), device=dev) - torch.repeat_interleave(starts, counts)
        wr = w_[rank].clamp(min=1)
        px = bx[rank, 0] + local % wr
        py = bx[rank, 2] + local // wr
        pix = py * width + px
        order = torch.argsort(pix * max(len(ids), 1) + rank)  # by pixel, then depth
        pix, g = pix[order], ids[rank[order]]
        px, py = px[order], py[order]

        dx = proj.means2d[c, g, 0] - (px.to(colors.dtype) + 0.5)
        dy = proj.means2d[c, g, 1] - (py.to(colors.dtype) + 0.5)
        a, b, cc = proj.conics[c, g].unbind(-1)
        sigma = 0.5 * (a * dx * dx + cc * dy * dy) + b * dx * dy
        alpha = torch.clamp(proj.opacities[c, g] * torch.exp(-sigma), max=ALPHA_MAX)
        skip = sigma < 0
        if truncate:
            skip = skip | (alpha < ALPHA_MIN)
        alpha = torch.where(skip, torch.zeros_like(alpha), alpha)
        log1m = torch.log1p(-alpha).double()
        # exclusive cumulative sum of log(1 - alpha) within each pixel's run (float64: long sums)
        csum = torch.cumsum(log1m, 0)
        first = torch.ones_like(pix, dtype=torch.bool)
        first[1:] = pix[1:] != pix[:-1]
        run_id = torch.cumsum(first.long(), 0) - 1
        run_base = (csum - log1m)[first]
        log_t = (csum - log1m - run_base[run_id]).to(colors.dtype)  # log T before this Gaussian
        with torch.no_grad():
            keep = (log_t + log1m.to(colors.dtype)) > math.log(T_MIN)
            if not truncate:
                keep = torch.ones_like(keep)
        weight = alpha * torch.exp(log_t) * keep
        img = torch.zeros(height * width, K, dtype=colors.dtype, device=dev).index_add(0, pix, weight[:, None] * colors[c, g])
        log_tf = torch.zeros(height * width, dtype=colors.dtype, device=dev).index_add(0, pix, log1m.to(colors.dtype) * keep)
        renders.append(img.reshape(height, width, K))
        alphas.append((1.0 - torch.exp(log_tf)).reshape(height, width, 1))
    return torch.stack(renders), torch.stack(alphas)
