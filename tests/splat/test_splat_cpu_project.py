"""The fused numba projection of the CPU backend against the torch reference projection (values, radii
and every gradient), including Gaussians whose Jacobian is clamped at 1.3x the field of view."""

from __future__ import annotations

import pytest
import torch
from splat_testlib import random_scene, scene_tensors

from dsg_env.splat import rasterization
from dsg_env.splat._cpu_project import project_cpu
from dsg_env.splat._torch_ref import project_gaussians


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("truncate", [True, False])
def test_fused_projection_matches_reference(dtype, tol, truncate):
    scene = random_scene(n=200, n_cams=2, width=40, height=30, seed=3, dtype=dtype)
    # wide Gaussians beside the image: their x/z is clamped, yet their footprint reaches the image
    scene["means"][5:10] = torch.tensor([[1.2, 0.1, 1.0], [-1.1, -0.2, 1.0], [0.1, 0.9, 1.0],
                                         [0.0, -0.95, 1.0], [1.5, 1.0, 1.5]], dtype=dtype)
    scene["scales"][5:10] = 0.4
    outs = {}
    for name, fn in (("ref", project_gaussians), ("cpu", project_cpu)):
        t = scene_tensors(scene, requires_grad=True)
        p = fn(t["means"], t["quats"], t["scales"], t["opacities"], t["viewmats"], t["Ks"].detach(), 40, 30,
               truncate=truncate)
        g = torch.Generator().manual_seed(0)
        loss = sum((x * torch.randn(x.shape, generator=g, dtype=dtype)).sum()
                   for x in (p.means2d, p.conics, p.depths, p.opacities))
        loss.backward()
        outs[name] = (p, {k: v.grad for k, v in t.items() if v.grad is not None})
    (p0, g0), (p1, g1) = outs["ref"], outs["cpu"]
    clamped = (p0.means2d[0, 5:10, 0] < 0) | (p0.means2d[0, 5:10, 0] > 40) | (p0.means2d[0, 5:10, 1] < 0)
    assert bool(clamped.any()) and bool((p0.radii[0, 5:10, 0] > 0).any())
    assert torch.equal(p0.radii, p1.radii)
    for a, b in ((p1.means2d, p0.means2d), (p1.conics, p0.conics), (p1.depths, p0.depths)):
        assert a.dtype == dtype and _rel(a.detach(), b.detach()) <= tol
    assert set(g0) == set(g1) == {"means", "quats", "scales", "opacities", "viewmats"}
    for k in g0:
        assert float(g0[k].abs().max()) > 0 and _rel(g1[k], g0[k]) <= tol, (k, _rel(g1[k], g0[k]))


def test_intrinsics_with_grad_use_the_reference_projection():
    scene = random_scene(n=30, n_cams=1, seed=2)
    t = scene_tensors(scene, requires_grad=True)
    Ks = t["Ks"].detach().clone().requires_grad_()
    with pytest.raises(ValueError, match="no gradient for Ks"):
        project_cpu(t["means"], t["quats"], t["scales"], t["opacities"], t["viewmats"], Ks, 20, 14)
    render, alphas, _ = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"],
                                      t["viewmats"], Ks, 20, 14, backend="cpu")
    (render.sum() + alphas.sum()).backward()
    assert Ks.grad is not None and float(Ks.grad.abs().max()) > 0
