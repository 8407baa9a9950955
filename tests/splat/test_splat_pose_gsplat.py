"""SE(3) pose increments, and the gsplat backend against the torch reference (CUDA only)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from splat_testlib import random_scene, scene_tensors

from dsg_env.splat import apply_pose_delta, rasterization, resolve_backend, se3_exp


def test_se3_exp_closed_form():
    rng = np.random.default_rng(0)
    for _ in range(5):
        v, w = rng.normal(size=3), rng.normal(size=3)
        T = se3_exp(torch.tensor(np.r_[v, w])).numpy()
        th = np.linalg.norm(w)
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        V = np.eye(3) + (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * W @ W
        np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(w).as_matrix(), atol=1e-10)
        np.testing.assert_allclose(T[:3, 3], V @ v, atol=1e-10)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1], atol=1e-12)
    assert torch.allclose(se3_exp(torch.zeros(6, dtype=torch.float64)), torch.eye(4, dtype=torch.float64))


def test_apply_pose_delta_batched_and_differentiable():
    vm = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    xi = torch.zeros(2, 6, dtype=torch.float64, requires_grad=True)
    out = apply_pose_delta(vm, xi)
    assert out.shape == (2, 4, 4)
    assert torch.autograd.gradcheck(lambda x: apply_pose_delta(vm, x), (xi,))
    with pytest.raises(ValueError, match="6"):
        se3_exp(torch.zeros(5))


def test_auto_backend_on_cpu():
    assert resolve_backend("auto", torch.device("cpu")) == "cpu"


cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")


@pytest.mark.cuda
@cuda
@pytest.mark.parametrize("n_cams", [1, 2])
@pytest.mark.parametrize("mode", ["RGB", "RGB+ED"])
def test_gsplat_matches_reference(n_cams, mode):
    pytest.importorskip("gsplat")
    scene = random_scene(n=300, n_cams=n_cams, width=40, height=30, seed=1, dtype=torch.float32, d=5)
    outs = {}
    for backend, dev in (("torch", "cpu"), ("gsplat", "cuda")):
        t = {k: v.to(dev).requires_grad_(k != "Ks") for k, v in scene_tensors(scene).items()}
        r, a, meta = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], t["viewmats"],
                                   t["Ks"], 40, 30, render_mode=mode, backend=backend)
        assert meta["backend"] == backend and meta["radii"].shape == (n_cams, 300)
        (r.square().sum() + a.sum()).backward()
        outs[backend] = [x.detach().cpu() for x in (r, a)] + [t[k].grad.cpu() for k in
                                                            ("means", "colors", "opacities", "viewmats")]
    for x, y in zip(outs["gsplat"], outs["torch"]):
        assert float((x - y).abs().max() / y.abs().max().clamp(min=1e-9)) < 2e-3
