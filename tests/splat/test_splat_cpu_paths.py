"""The fast CPU kernels' internal paths: the radix depth order, and the forward's exp(-sigma) recurrence over
whole box rows, over row spans (thin tilted ellipses) and the exp-per-pixel fallback (huge conics), each held
to the torch reference (values and every gradient)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from splat_testlib import DT, random_scene, scene_tensors

from dsg_env.splat import rasterization
from dsg_env.splat._cpu import REC_MAX, SPAN_SIGMA, _depth_orders
from dsg_env.splat._cpu_project import project_cpu


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [0, 1, 7, 3000])
def test_depth_order_is_numpys_stable_argsort(dtype, n):
    rng = np.random.default_rng(n)
    d = (rng.normal(size=(2, n)) * 3).astype(dtype)
    if n > 10:
        d[:, ::7] = d[:, 3:4]  # ties keep index order
        d[0, ::11] = -0.0  # the two zeros are equal
        d[0, 5::13] = 0.0
    radii = rng.integers(0, 3, size=(2, n, 2))
    got = _depth_orders(d, radii)
    for c in range(2):
        ids = np.flatnonzero((radii[c, :, 0] > 0) & (radii[c, :, 1] > 0))
        np.testing.assert_array_equal(got[c], ids[np.argsort(d[c, ids], kind="stable")])


def _path_scene():
    """48x32 random scene plus thin 45-degree ellipses (box corners far outside them), big round Gaussians
    (rows longer than EXP_ANCHOR pixels) and sub-pixel ones (huge conics when eps2d = 0)."""
    scene = random_scene(n=120, n_cams=1, width=48, height=32, seed=21, d=3)
    f = float(scene["Ks"][0, 0, 0])
    extra = []
    half = math.pi / 8  # 45 degrees about the optical axis
    for i, (u, v, sx, sy, q) in enumerate([
        (10, 10, 0.25, 0.004, (math.cos(half), 0, 0, math.sin(half))),  # thin, tilted
        (30, 20, 0.3, 0.003, (math.cos(half), 0, 0, -math.sin(half))),
        (24, 16, 0.4, 0.4, (1.0, 0, 0, 0)),  # ~14 px std: long rows
        (12, 24, 0.002, 0.002, (1.0, 0, 0, 0)),  # ~0.06 px std
        (36, 8, 0.0015, 0.002, (1.0, 0, 0, 0)),
    ]):
        z = 2.0 + 0.1 * i
        extra.append(([(u - 24) * z / f, (v - 16) * z / f, z], q, [sx, sy, 0.004], 0.7))
    scene["means"] = torch.cat([scene["means"], torch.tensor([e[0] for e in extra], dtype=DT)])
    scene["quats"] = torch.cat([scene["quats"], torch.tensor([e[1] for e in extra], dtype=DT)])
    scene["scales"] = torch.cat([scene["scales"], torch.tensor([e[2] for e in extra], dtype=DT)])
    scene["opacities"] = torch.cat([scene["opacities"], torch.tensor([e[3] for e in extra], dtype=DT)])
    scene["colors"] = torch.cat([scene["colors"], torch.rand(len(extra), 3, dtype=DT,
                                                             generator=torch.Generator().manual_seed(4))])
    return scene


def _corner_sigma(proj):
    """Largest sigma at the corner pixels of each Gaussian's footprint box (on the image)."""
    m, con, r = proj.means2d[0].double(), proj.conics[0].double(), proj.radii[0].double()
    best = torch.zeros(m.shape[0], dtype=DT)
    for sx in (-1, 1):
        for sy in (-1, 1):
            dx, dy = sx * (r[:, 0] - 0.5), sy * (r[:, 1] - 0.5)
            s = 0.5 * (con[:, 0] * dx * dx + con[:, 2] * dy * dy) + con[:, 1] * dx * dy
            best = torch.maximum(best, s)
    return best


@pytest.mark.parametrize("eps2d", [0.3, 0.0])
@pytest.mark.parametrize("tile_size", [16, 64])
def test_recurrence_paths_match_reference(eps2d, tile_size):
    scene = _path_scene()
    t0 = scene_tensors(scene)
    proj = project_cpu(t0["means"], t0["quats"], t0["scales"], t0["opacities"], t0["viewmats"], t0["Ks"],
                       scene["width"], scene["height"], eps2d=eps2d)
    drawn = (proj.radii[0] > 0).all(-1)
    assert bool(drawn[-5:].all())
    assert float(_corner_sigma(proj)[drawn].max()) > 2 * SPAN_SIGMA  # the span path runs
    if eps2d == 0.0:  # the exp-per-pixel path runs
        assert float(proj.conics[0, drawn][:, [0, 2]].max()) > REC_MAX
    outs = {}
    for backend in ("torch", "cpu"):
        t = scene_tensors(scene, requires_grad=True)
        render, alphas, _ = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"],
                                          t["viewmats"], t["Ks"], scene["width"], scene["height"], eps2d=eps2d,
                                          render_mode="RGB+ED", backend=backend, tile_size=tile_size)
        g = torch.Generator().manual_seed(3)
        ((render * torch.randn(render.shape, generator=g, dtype=DT)).sum()
         + (alphas * torch.randn(alphas.shape, generator=g, dtype=DT)).sum()).backward()
        outs[backend] = (render.detach(), alphas.detach(), {k: v.grad for k, v in t.items() if v.requires_grad})
    (r0, a0, g0), (r1, a1, g1) = outs["torch"], outs["cpu"]
    assert float(a0.max()) > 0.9
    assert float((r1 - r0).abs().max()) <= 1e-9 * float(r0.abs().max())
    assert float((a1 - a0).abs().max()) <= 1e-9
    for k in g0:
        assert float(g0[k].abs().max()) > 0, k
        err = float((g1[k] - g0[k]).abs().max() / g0[k].abs().max())
        assert err <= 1e-9, (k, err)
