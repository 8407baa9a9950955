"""Shared test helpers for dsg_env.splat: random scenes and an independent float64 brute-force renderer."""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

DT = torch.float64


def random_scene(n: int = 40, n_cams: int = 1, width: int = 20, height: int = 14, seed: int = 0,
                 dtype=DT, d: int = 3):
    """Small random scene: Gaussians in front of the cameras plus a few behind / off-image / stacked opaque.

    Returns:
        dict of tensors ``means, quats, scales, opacities, colors, viewmats, Ks`` and ``width, height``.
    """
    g = torch.Generator().manual_seed(seed)
    f = 1.2 * width
    z = 1.5 + 2.0 * torch.rand(n, generator=g, dtype=DT)
    u = (torch.rand(n, generator=g, dtype=DT) * 1.2 - 0.1) * width
    v = (torch.rand(n, generator=g, dtype=DT) * 1.2 - 0.1) * height
    means = torch.stack([(u - width / 2) * z / f, (v - height / 2) * z / f, z], -1)
    px_std = 0.4 + 2.5 * torch.rand(n, generator=g, dtype=DT)
    scales = (px_std * z / f)[:, None] * (0.4 + torch.rand(n, 3, generator=g, dtype=DT))
    quats = torch.randn(n, 4, generator=g, dtype=DT)
    opac = 0.05 + 0.9 * torch.rand(n, generator=g, dtype=DT)
    if n >= 8:
        means[0, 2] = -1.0  # behind the camera
        means[1] = torch.tensor([30.0, 0.0, 2.0], dtype=DT)  # far off the image
        # three near-opaque Gaussians stacked on one spot: transmittance hits the early stop
        means[2:5] = torch.tensor([0.0, 0.0, 2.0], dtype=DT) + 0.01 * torch.arange(3, dtype=DT)[:, None]
        scales[2:5] = 0.15
        opac[2:5] = 0.995
    colors = torch.rand(n, d, generator=g, dtype=DT)
    viewmats = torch.eye(4, dtype=DT)[None].repeat(n_cams, 1, 1)
    for c in range(1, n_cams):
        rot = Rotation.from_rotvec([0.02 * c, -0.03 * c, 0.01]).as_matrix()
        viewmats[c, :3, :3] = torch.tensor(rot, dtype=DT)
        viewmats[c, :3, 3] = torch.tensor([0.05 * c, -0.02, 0.1], dtype=DT)
    Ks = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=DT)[None].repeat(n_cams, 1, 1)
    out = dict(means=means, quats=quats, scales=scales, opacities=opac, colors=colors, viewmats=viewmats, Ks=Ks)
    out = {k: t.to(dtype) for k, t in out.items()}
    out.update(width=width, height=height)
    return out


def brute_force(scene: dict, cam: int = 0, near: float = 0.01, far: float = 1e10, eps2d: float = 0.3,
                background=None, truncate: bool = True):
    """Per-pixel loop over all Gaussians, float64, no tiling and no footprint boxes.

    Written independently of the package (scipy rotations, explicit loops) from the spec:
    gsplat's EWA projection with clamping and eps2d, opacity-aware culling, stable depth sort,
    ``alpha = min(0.99, o exp(-sigma))``, skip ``alpha < 1/255``, stop before ``T <= 1e-4``.

    Returns:
        ``(colors [H, W, D], alpha [H, W], depth_accum [H, W], radii_visible [N] bool)`` as numpy.
    """
    W, H = scene["width"], scene["height"]
    m = scene["means"].detach().double().numpy()
    q = scene["quats"].detach().double().numpy()
    s = scene["scales"].detach().double().numpy()
    o = scene["opacities"].detach().double().numpy()
    col = scene["colors"].detach().double().numpy()
    vm = scene["viewmats"][cam].detach().double().numpy()
    K = scene["Ks"][cam].detach().double().numpy()
    n = m.shape[0]
    D = col.shape[1]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    proj = []
    for i in range(n):
        Rq = Rotation.from_quat(q[i, [1, 2, 3, 0]]).as_matrix()  # scipy is xyzw
        cov = Rq @ np.diag(s[i] ** 2) @ Rq.T
        pc = vm[:3, :3] @ m[i] + vm[:3, 3]
        covc = vm[:3, :3] @ cov @ vm[:3, :3].T
        x, y, z = pc
        if not (near < z < far):
            proj.append(None)
            continue
        limx_p = (W - cx) / fx + 0.3 * (0.5 * W / fx)
        limx_n = cx / fx + 0.3 * (0.5 * W / fx)
        limy_p = (H - cy) / fy + 0.3 * (0.5 * H / fy)
        limy_n = cy / fy + 0.3 * (0.5 * H / fy)
        tx = z * min(max(x / z, -limx_n), limx_p)
        ty = z * min(max(y / z, -limy_n), limy_p)
        J = np.array([[fx / z, 0, -fx * tx / z**2], [0, fy / z, -fy * ty / z**2]])
        c2 = J @ covc @ J.T + eps2d * np.eye(2)
        det = np.linalg.det(c2)
        if det <= 0:
            proj.append(None)
            continue
        conic = np.linalg.inv(c2)
        mx, my = fx * x / z + cx, fy * y / z + cy
        if truncate:
            if o[i] < 1 / 255:
                proj.append(None)
                continue
            ext = min(3.33, math.sqrt(2 * math.log(o[i] * 255)))
            rx, ry = math.ceil(ext * math.sqrt(c2[0, 0])), math.ceil(ext * math.sqrt(c2[1, 1]))
            if mx + rx <= 0 or mx - rx >= W or my + ry <= 0 or my - ry >= H or rx <= 0 or ry <= 0:
                proj.append(None)
                continue
        proj.append((mx, my, conic, z))
    depths = np.array([p[3] if p is not None else np.inf for p in proj])
    order = [i for i in np.argsort(depths, kind="stable") if proj[i] is not None]
    img = np.zeros((H, W, D))
    acc_d = np.zeros((H, W))
    alpha_img = np.zeros((H, W))
    a_min = 1 / 255 if truncate else 0.0
    t_min = 1e-4 if truncate else 0.0
    for py in range(H):
        for px in range(W):
            T = 1.0
            for i in order:
                mx, my, conic, z = proj[i]
                d = np.array([mx - (px + 0.5), my - (py + 0.5)])
                sigma = 0.5 * d @ conic @ d
                if sigma < 0:
                    continue
                alpha = min(0.99, o[i] * math.exp(-sigma))
                if alpha < a_min:
                    continue
                nt = T * (1 - alpha)
                if nt <= t_min:
                    break
                img[py, px] += col[i] * alpha * T
                acc_d[py, px] += z * alpha * T
                T = nt
            alpha_img[py, px] = 1 - T
            if background is not None:
                img[py, px] += T * np.asarray(background)
    visible = np.array([p is not None for p in proj])
    return img, alpha_img, acc_d, visible


def scene_tensors(scene: dict, requires_grad: bool = False):
    """The tensor entries of ``scene`` (cloned), optionally requiring grad."""
    keys = ["means", "quats", "scales", "opacities", "colors", "viewmats", "Ks"]
    return {k: scene[k].clone().requires_grad_(requires_grad and k != "Ks") for k in keys}
