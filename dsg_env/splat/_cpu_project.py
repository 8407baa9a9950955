"""Fused EWA projection for the fast CPU backend: one numba kernel forward, one hand-written backward.

The same mathematics as :func:`dsg_env.splat._torch_ref.project_gaussians` (which stays the test
oracle: ``tests/splat`` compares every gradient of the two backends), without the ~60 small torch
ops and their autograd graph: at 20k Gaussians the torch projection took 16 ms fwd+bwd, about a
quarter of a whole 160x120 fwd+bwd. Gradients flow to means, quats, scales and viewmats; ``Ks``
must not require grad (``rasterization`` falls back to the torch projection when it does).
Arithmetic is float64 inside the kernels; outputs have the input dtype.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dsg_env.splat import _cpu  # noqa: F401  (sets numba's threading-layer priority before any parallel launch)
from dsg_env.splat._torch_ref import ALPHA_MIN, EXTEND_MAX, Projection

__all__ = ["project_cpu"]

_JIT = dict(cache=True, fastmath=False, error_model="numpy")


@nb.njit(inline="always", **_JIT)
def _rotmat(qw, qx, qy, qz, r):  # pragma: no cover - numba
    r[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    r[0, 1] = 2 * (qx * qy - qw * qz)
    r[0, 2] = 2 * (qx * qz + qw * qy)
    r[1, 0] = 2 * (qx * qy + qw * qz)
    r[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    r[1, 2] = 2 * (qy * qz - qw * qx)
    r[2, 0] = 2 * (qx * qz - qw * qy)
    r[2, 1] = 2 * (qy * qz + qw * qx)
    r[2, 2] = 1 - 2 * (qx * qx + qy * qy)


@nb.njit(inline="always", **_JIT)
def _camera_mean(views, Ks, means, c, n, width, height, near, far):  # pragma: no cover - numba
    """Camera-frame mean, depth validity and the clamped x/z, y/z of the EWA Jacobian (gsplat persp_proj).

    Returns ``fx, fy, cx, cy, mx, my, tz, ok, tzs, ux, uy, free_x, free_y``: ``tzs`` is the depth used for
    division (1 when culled), ``free_x``/``free_y`` say the clamp is inactive (the gradient flows).
    """
    fx, fy, cx, cy = Ks[c, 0, 0], Ks[c, 1, 1], Ks[c, 0, 2], Ks[c, 1, 2]
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * tan_x, cx / fx + 0.3 * tan_x
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * tan_y, cy / fy + 0.3 * tan_y
    mx = views[c, 0, 0] * means[n, 0] + views[c, 0, 1] * means[n, 1] + views[c, 0, 2] * means[n, 2] + views[c, 0, 3]
    my = views[c, 1, 0] * means[n, 0] + views[c, 1, 1] * means[n, 1] + views[c, 1, 2] * means[n, 2] + views[c, 1, 3]
    tz = views[c, 2, 0] * means[n, 0] + views[c, 2, 1] * means[n, 1] + views[c, 2, 2] * means[n, 2] + views[c, 2, 3]
    ok = tz > near and tz < far
    tzs = tz if ok else 1.0
    rx, ry = mx / tzs, my / tzs
    ux = max(min(rx, lim_xp), -lim_xn)
    uy = max(min(ry, lim_yp), -lim_yn)
    return fx, fy, cx, cy, mx, my, tz, ok, tzs, ux, uy, -lim_xn < rx < lim_xp, -lim_yn < ry < lim_yp


@nb.njit(inline="always", **_JIT)
def _cov_column(views, c, rq, scales, n, j):  # pragma: no cover - numba
    """Column j of the camera-frame ``M = R Rq S`` (the covariance is ``M M^T``)."""
    m0 = (views[c, 0, 0] * rq[0, j] + views[c, 0, 1] * rq[1, j] + views[c, 0, 2] * rq[2, j]) * scales[n, j]
    m1 = (views[c, 1, 0] * rq[0, j] + views[c, 1, 1] * rq[1, j] + views[c, 1, 2] * rq[2, j]) * scales[n, j]
    m2 = (views[c, 2, 0] * rq[0, j] + views[c, 2, 1] * rq[1, j] + views[c, 2, 2] * rq[2, j]) * scales[n, j]
    return m0, m1, m2


@nb.njit(parallel=True, **_JIT)
def _project_fwd(means, quats, scales, opac, views, Ks, width, height, near, far, eps2d, truncate,
                 means2d, conics, depths, radii, jm, abc):  # pragma: no cover - numba
    C = views.shape[0]
    N = means.shape[0]
    for n in nb.prange(N):
        rq = np.empty((3, 3))
        qn = math.sqrt(quats[n, 0] ** 2 + quats[n, 1] ** 2 + quats[n, 2] ** 2 + quats[n, 3] ** 2)
        _rotmat(quats[n, 0] / qn, quats[n, 1] / qn, quats[n, 2] / qn, quats[n, 3] / qn, rq)
        o = opac[n]
        for c in range(C):
            fx, fy, cx, cy, m0, m1, tz, ok, tzs, ux, uy, _fx, _fy = _camera_mean(views, Ks, means, c, n, width,
                                                                                height, near, far)
            # rows of J M, M = R Rq S the camera-frame covariance factor, J the clamped EWA Jacobian
            a = eps2d
            b = 0.0
            cc = eps2d
            for j in range(3):
                mj0, mj1, mj2 = _cov_column(views, c, rq, scales, n, j)
                j0 = fx / tzs * (mj0 - ux * mj2)
                j1 = fy / tzs * (mj1 - uy * mj2)
                jm[c, n, 0, j] = j0
                jm[c, n, 1, j] = j1
                a += j0 * j0
                b += j0 * j1
                cc += j1 * j1
            abc[c, n, 0] = a
            abc[c, n, 1] = b
            abc[c, n, 2] = cc
            det = a * cc - b * b
            ds = max(det, 1e-10)
            conics[c, n, 0] = cc / ds
            conics[c, n, 1] = -b / ds
            conics[c, n, 2] = a / ds
            mx = fx * m0 / tzs + cx
            my = fy * m1 / tzs + cy
            means2d[c, n, 0] = mx
            means2d[c, n, 1] = my
            depths[c, n] = tz
            valid = ok and det > 0
            if truncate:
                ext = min(math.sqrt(2.0 * math.log(max(o, ALPHA_MIN) / ALPHA_MIN)), EXTEND_MAX)
                rx = math.ceil(ext * math.sqrt(max(a, 0.0)))
                ry = math.ceil(ext * math.sqrt(max(cc, 0.0)))
                inside = mx + rx > 0 and mx - rx < width and my + ry > 0 and my - ry < height
                valid = valid and o >= ALPHA_MIN and inside and rx > 0 and ry > 0
            else:
                rx = float(width + height)
                ry = rx
            radii[c, n, 0] = int(min(rx, 2.0**30)) if valid else 0
            radii[c, n, 1] = int(min(ry, 2.0**30)) if valid else 0


@nb.njit(parallel=True, **_JIT)
def _project_bwd(means, quats, scales, views, Ks, width, height, near, far, jm, abc, v_means2d, v_conics,
                 v_depths, v_means, v_quats, v_scales, v_view_n):  # pragma: no cover - numba
    C = views.shape[0]
    N = means.shape[0]
    for n in nb.prange(N):
        rq = np.empty((3, 3))
        qn = math.sqrt(quats[n, 0] ** 2 + quats[n, 1] ** 2 + quats[n, 2] ** 2 + quats[n, 3] ** 2)
        qw, qx, qy, qz = quats[n, 0] / qn, quats[n, 1] / qn, quats[n, 2] / qn, quats[n, 3] / qn
        _rotmat(qw, qx, qy, qz, rq)
        v_mq = np.zeros((3, 3))  # gradient of Mq = Rq S (world-frame), summed over cameras
        for c in range(C):
            fx, fy, _cx, _cy, m0, m1, tz, ok, tzs, ux, uy, free_x, free_y = _camera_mean(
                views, Ks, means, c, n, width, height, near, far)
            a, b, cc = abc[c, n, 0], abc[c, n, 1], abc[c, n, 2]  # 2D covariance incl. eps2d
            vA, vB, vC = v_conics[c, n, 0], v_conics[c, n, 1], v_conics[c, n, 2]
            det = a * cc - b * b
            if det > 1e-10:
                # conic = (c, -b, a) / det: d/da, d/db, d/dc by the quotient rule
                d2 = det * det
                va = -vA * cc * cc / d2 + vB * b * cc / d2 + vC * (1.0 / det - a * cc / d2)
                vb = 2.0 * vA * cc * b / d2 + vB * (-1.0 / det - 2.0 * b * b / d2) + 2.0 * vC * a * b / d2
                vc = vA * (1.0 / det - a * cc / d2) + vB * a * b / d2 - vC * a * a / d2
            else:
                va = vC / 1e-10
                vb = -vB / 1e-10
                vc = vA / 1e-10
            # a = |jm0|^2 + eps, b = jm0.jm1, c = |jm1|^2 + eps
            vj0 = np.empty(3)
            vj1 = np.empty(3)
            for j in range(3):
                vj0[j] = 2.0 * va * jm[c, n, 0, j] + vb * jm[c, n, 1, j]
                vj1[j] = 2.0 * vc * jm[c, n, 1, j] + vb * jm[c, n, 0, j]
            # jm0 = fx/tz (M0 - ux M2), jm1 = fy/tz (M1 - uy M2), M = R Mq
            v_m = np.zeros(3)  # camera-frame mean
            v_ux = 0.0
            v_uy = 0.0
            v_f0 = 0.0
            v_f1 = 0.0
            for j in range(3):
                mj0, mj1, mj2 = _cov_column(views, c, rq, scales, n, j)
                f0 = fx / tzs
                f1 = fy / tzs
                v_f0 += vj0[j] * (mj0 - ux * mj2)
                v_f1 += vj1[j] * (mj1 - uy * mj2)
                v_ux -= f0 * vj0[j] * mj2
                v_uy -= f1 * vj1[j] * mj2
                vM0 = f0 * vj0[j]
                vM1 = f1 * vj1[j]
                vM2 = -f0 * ux * vj0[j] - f1 * uy * vj1[j]
                # M[:, j] = R Mq[:, j]: v_R += vM Mq^T, v_Mq = R^T vM
                for i in range(3):
                    mq_ij = rq[i, j] * scales[n, j]
                    v_view_n[c, n, 0, i] += vM0 * mq_ij
                    v_view_n[c, n, 1, i] += vM1 * mq_ij
                    v_view_n[c, n, 2, i] += vM2 * mq_ij
                    v_mq[i, j] += views[c, 0, i] * vM0 + views[c, 1, i] * vM1 + views[c, 2, i] * vM2
            # means2d = (fx x/z + cx, fy y/z + cy), depth = z
            v_m[0] += v_means2d[c, n, 0] * fx / tzs
            v_m[1] += v_means2d[c, n, 1] * fy / tzs
            v_tz = v_depths[c, n]
            if ok:
                v_tz -= (v_means2d[c, n, 0] * fx * m0 + v_means2d[c, n, 1] * fy * m1) / (tzs * tzs)
                v_tz -= (v_f0 * fx + v_f1 * fy) / (tzs * tzs)
                if free_x:
                    v_m[0] += v_ux / tzs
                    v_tz -= v_ux * m0 / (tzs * tzs)
                if free_y:
                    v_m[1] += v_uy / tzs
                    v_tz -= v_uy * m1 / (tzs * tzs)
            else:
                if free_x:
                    v_m[0] += v_ux
                if free_y:
                    v_m[1] += v_uy
            v_m[2] += v_tz
            # m = R mean + t
            for i in range(3):
                v_means[n, i] += views[c, 0, i] * v_m[0] + views[c, 1, i] * v_m[1] + views[c, 2, i] * v_m[2]
                for k in range(3):
                    v_view_n[c, n, i, k] += v_m[i] * means[n, k]
                v_view_n[c, n, i, 3] += v_m[i]
        # Mq[i, j] = Rq[i, j] s[j]
        G = np.empty((3, 3))
        for j in range(3):
            s = 0.0
            for i in range(3):
                s += v_mq[i, j] * rq[i, j]
                G[i, j] = v_mq[i, j] * scales[n, j]
            v_scales[n, j] = s
        vw = 2 * (-qz * G[0, 1] + qy * G[0, 2] + qz * G[1, 0] - qx * G[1, 2] - qy * G[2, 0] + qx * G[2, 1])
        vx = 2 * (qy * G[0, 1] + qz * G[0, 2] + qy * G[1, 0] - 2 * qx * G[1, 1] - qw * G[1, 2]
                  + qz * G[2, 0] + qw * G[2, 1] - 2 * qx * G[2, 2])
        vy = 2 * (-2 * qy * G[0, 0] + qx * G[0, 1] + qw * G[0, 2] + qx * G[1, 0] + qz * G[1, 2]
                  - qw * G[2, 0] + qz * G[2, 1] - 2 * qy * G[2, 2])
        vz = 2 * (-2 * qz * G[0, 0] - qw * G[0, 1] + qx * G[0, 2] + qw * G[1, 0] - 2 * qz * G[1, 1]
                  + qy * G[1, 2] + qx * G[2, 0] + qy * G[2, 1])
        # q = q_raw / |q_raw|: v_raw = (v - q (q . v)) / |q_raw|
        dot = qw * vw + qx * vx + qy * vy + qz * vz
        v_quats[n, 0] = (vw - qw * dot) / qn
        v_quats[n, 1] = (vx - qx * dot) / qn
        v_quats[n, 2] = (vy - qy * dot) / qn
        v_quats[n, 3] = (vz - qz * dot) / qn


def _np64(x: Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().numpy(), dtype=np.float64)


class _ProjectGaussians(torch.autograd.Function):
    """Fused projection; gradients to means, quats, scales and viewmats (not Ks, not opacities)."""

    @staticmethod
    def forward(ctx, means, quats, scales, viewmats, opacities, Ks, width, height, near, far, eps2d,
                truncate):
        C, N = viewmats.shape[0], means.shape[0]
        args = (_np64(means), _np64(quats), _np64(scales), _np64(opacities), _np64(viewmats), _np64(Ks))
        means2d = np.empty((C, N, 2))
        conics = np.empty((C, N, 3))
        depths = np.empty((C, N))
        radii = np.empty((C, N, 2), np.int32)
        jm = np.empty((C, N, 2, 3))
        abc = np.empty((C, N, 3))
        _project_fwd(*args, width, height, near, far, eps2d, truncate, means2d, conics, depths, radii, jm,
                     abc)
        ctx.saved = (args, jm, abc, width, height, near, far)
        ctx.dtype = means.dtype
        out = [torch.from_numpy(x).to(means.dtype) for x in (means2d, conics, depths)]
        r = torch.from_numpy(radii)
        ctx.mark_non_differentiable(r)
        return (*out, r)

    @staticmethod
    def backward(ctx, v_means2d, v_conics, v_depths, _v_radii):
        (means, quats, scales, _opac, views, Ks), jm, abc, width, height, near, far = ctx.saved
        C, N = views.shape[0], means.shape[0]
        v_means = np.zeros((N, 3))
        v_quats = np.empty((N, 4))
        v_scales = np.empty((N, 3))
        v_view_n = np.zeros((C, N, 4, 4))
        g = [np.zeros((C, N, d)) if v is None else _np64(v).reshape(C, N, d)
             for v, d in ((v_means2d, 2), (v_conics, 3), (v_depths, 1))]
        _project_bwd(means, quats, scales, views, Ks, width, height, near, far, jm, abc, g[0], g[1],
                     g[2][..., 0], v_means, v_quats, v_scales, v_view_n)
        dt = ctx.dtype
        v_views = torch.from_numpy(v_view_n.sum(axis=1)).to(dt)
        return (torch.from_numpy(v_means).to(dt), torch.from_numpy(v_quats).to(dt),
                torch.from_numpy(v_scales).to(dt), v_views, None, None, None, None, None, None, None, None)


def project_cpu(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, viewmats: Tensor, Ks: Tensor,
                width: int, height: int, near_plane: float = 0.01, far_plane: float = 1e10,
                eps2d: float = 0.3, truncate: bool = True) -> Projection:
    """:func:`~dsg_env.splat._torch_ref.project_gaussians` computed by the fused numba kernels.

    Same arguments and result; ``Ks`` must not require grad. Opacities pass through (broadcast
    over cameras by torch, so their gradient is autograd's).
    """
    if Ks.requires_grad:
        raise ValueError("project_cpu has no gradient for Ks; use the torch projection")
    means2d, conics, depths, radii = _ProjectGaussians.apply(
        means, quats, scales, viewmats, opacities, Ks, width, height, float(near_plane), float(far_plane),
        float(eps2d), bool(truncate),
    )
    opac = opacities[None, :].expand(viewmats.shape[0], -1)
    return Projection(means2d=means2d, conics=conics, depths=depths, opacities=opac, radii=radii)


def warmup() -> None:
    """Compile (or load from the numba cache) the projection kernels on a one-Gaussian scene."""
    means = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64, requires_grad=True)
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    p = project_cpu(means, q, torch.full((1, 3), 0.1, dtype=torch.float64), torch.tensor([0.8], dtype=torch.float64),
                    torch.eye(4, dtype=torch.float64)[None],
                    torch.tensor([[[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]]], dtype=torch.float64), 8, 8)
    (p.means2d.sum() + p.conics.sum() + p.depths.sum()).backward()
