"""dsg_env.splat.rasterization: brute-force agreement, fast vs reference (values and gradients),
finite-difference gradients (parameters and pose), bad input and empty renders."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from splat_testlib import DT, brute_force, random_scene, scene_tensors

from dsg_env.splat import apply_pose_delta, rasterization

CPU_BACKENDS = ["torch", "cpu"]


def _render(t, scene, **kw):
    return rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], t["viewmats"],
                         t["Ks"], scene["width"], scene["height"], **kw)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
@pytest.mark.parametrize("n_cams", [1, 2])
@pytest.mark.parametrize("mode", ["RGB", "RGB+ED", "D"])
def test_matches_brute_force(backend, n_cams, mode):
    scene = random_scene(n=40, n_cams=n_cams, seed=n_cams)
    t = scene_tensors(scene)
    render, alphas, meta = _render(t, scene, render_mode=mode, backend=backend)
    H, W = scene["height"], scene["width"]
    D = 1 if mode == "D" else 3 + (mode == "RGB+ED")
    assert render.shape == (n_cams, H, W, D) and alphas.shape == (n_cams, H, W, 1)
    assert meta["backend"] == backend
    assert meta["radii"].shape == (n_cams, 40) and meta["means2d"].shape == (n_cams, 40, 2)
    for c in range(n_cams):
        img, alpha, acc_d, visible = brute_force(scene, cam=c)
        assert 0.2 < alpha.mean() < 1.0  # the scene really overlaps
        assert alpha.max() > 0.995  # the stacked opaque Gaussians overlap
        np.testing.assert_allclose(alphas[c, ..., 0].numpy(), alpha, atol=1e-10)
        np.testing.assert_array_equal(meta["radii"][c].numpy() > 0, visible)
        if mode == "D":
            np.testing.assert_allclose(render[c, ..., 0].numpy(), acc_d, atol=1e-9)
        else:
            np.testing.assert_allclose(render[c, ..., :3].numpy(), img, atol=1e-10)
        if mode == "RGB+ED":
            ed = acc_d / np.maximum(alpha, 1e-10)
            np.testing.assert_allclose(render[c, ..., 3].numpy(), ed, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_background_matches_brute_force(backend):
    scene = random_scene(n=30, n_cams=1, seed=5)
    bg = torch.tensor([[0.2, 0.5, 0.9]], dtype=DT)
    render, alphas, _ = _render(scene_tensors(scene), scene, backgrounds=bg, backend=backend)
    img, alpha, _, _ = brute_force(scene, background=bg[0].numpy())
    np.testing.assert_allclose(render[0].numpy(), img, atol=1e-10)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


@pytest.mark.parametrize("n_cams", [1, 2])
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 1e-4)])
@pytest.mark.parametrize("d", [1, 5])
def test_fast_matches_reference_values_and_gradients(n_cams, dtype, tol, d):
    scene = random_scene(n=300, n_cams=n_cams, width=40, height=30, seed=11, dtype=dtype, d=d)
    bg = torch.rand(n_cams, d, dtype=dtype, generator=torch.Generator().manual_seed(2))
    outs = {}
    for backend in CPU_BACKENDS:
        t = scene_tensors(scene, requires_grad=True)
        bgt = bg.clone().requires_grad_()
        render, alphas, meta = _render(t, scene, render_mode="RGB+ED", backgrounds=bgt, backend=backend)
        g = torch.Generator().manual_seed(3)
        w_r = torch.randn(render.shape, generator=g, dtype=dtype)
        w_a = torch.randn(alphas.shape, generator=g, dtype=dtype)
        ((render * w_r).sum() + (alphas * w_a).sum()).backward()
        grads = {k: v.grad for k, v in t.items() if v.requires_grad}
        grads["backgrounds"] = bgt.grad
        outs[backend] = (render.detach(), alphas.detach(), grads)
    (r0, a0, g0), (r1, a1, g1) = outs["torch"], outs["cpu"]
    assert _rel(r1, r0) <= tol and _rel(a1, a0) <= tol
    for k in g0:
        assert g0[k] is not None and g1[k] is not None, k
        assert float(g0[k].abs().max()) > 0, k
        assert _rel(g1[k], g0[k]) <= tol, (k, _rel(g1[k], g0[k]))


@pytest.mark.parametrize("n_cams", [1, 2])
def test_one_hot_channels_match_reference(n_cams):
    # the map's object channels: each Gaussian non-zero in RGB plus one of 6 one-hot channels (the CPU
    # kernels composite only a Gaussian's non-zero channels; gradients still reach every channel)
    scene = random_scene(n=300, n_cams=n_cams, width=40, height=30, seed=12, d=3)
    onehot = torch.nn.functional.one_hot(torch.arange(300) % 6, 6).to(DT)
    onehot[::7] = 0.0  # and some Gaussians in no object channel
    scene["colors"] = torch.cat([scene["colors"], onehot], dim=1)
    outs = {}
    for backend in CPU_BACKENDS:
        t = scene_tensors(scene, requires_grad=True)
        render, alphas, _ = _render(t, scene, render_mode="RGB+D", backend=backend)
        g = torch.Generator().manual_seed(3)
        ((render * torch.randn(render.shape, generator=g, dtype=DT)).sum()
         + (alphas * torch.randn(alphas.shape, generator=g, dtype=DT)).sum()).backward()
        outs[backend] = (render.detach(), alphas.detach(), {k: v.grad for k, v in t.items() if v.requires_grad})
    (r0, a0, g0), (r1, a1, g1) = outs["torch"], outs["cpu"]
    assert float(r0[..., 3:9].amax()) > 0.5  # the object channels are drawn
    assert _rel(r1, r0) <= 1e-9 and _rel(a1, a0) <= 1e-9
    for k in g0:
        assert float(g0[k].abs().max()) > 0, k
        assert _rel(g1[k], g0[k]) <= 1e-9, (k, _rel(g1[k], g0[k]))


@pytest.mark.parametrize("n_cams", [1, 2])
def test_label_channels_are_the_one_hot_features(n_cams):
    # labels=[N] (-1: none) with n_labels=M render what one_hot(labels, M) appended to colors renders, after the
    # colours and before depth, with no background on them: the cpu kernels' label channels against the torch
    # reference compositing dense one-hots, values and every gradient
    scene = random_scene(n=300, n_cams=n_cams, width=40, height=30, seed=13, d=3)
    labels = torch.arange(300) % 7 - 1  # -1 and 0..5
    bg = torch.tensor([[0.2, 0.5, 0.9]] * n_cams, dtype=DT)
    outs = {}
    for backend, lab in (("torch", False), ("cpu", True), ("cpu", False)):
        t = scene_tensors(scene, requires_grad=True)
        cols = t["colors"]
        if lab:
            kw = {"labels": labels, "n_labels": 6}
        else:
            t["colors"] = torch.cat([t["colors"], torch.nn.functional.one_hot(labels + 1, 7)[:, 1:].to(DT)], dim=1)
            kw = {}
        render, alphas, _ = _render(t, scene, render_mode="RGB+ED", backend=backend,
                                    backgrounds=torch.cat([bg, torch.zeros(n_cams, 6 * (not lab), dtype=DT)], 1), **kw)
        assert render.shape == (n_cams, 30, 40, 3 + 6 + 1)
        g = torch.Generator().manual_seed(3)
        ((render * torch.randn(render.shape, generator=g, dtype=DT)).sum()
         + (alphas * torch.randn(alphas.shape, generator=g, dtype=DT)).sum()).backward()
        grads = {k: v.grad for k, v in t.items() if v.requires_grad and k != "colors"}
        outs[(backend, lab)] = (render.detach(), alphas.detach(), grads, cols.grad)
    ref = outs[("torch", False)]
    assert float(ref[0][..., 3:9].amax()) > 0.5  # the label channels are drawn
    for key in (("cpu", True), ("cpu", False)):
        r, a, g, gc = outs[key]
        assert _rel(r, ref[0]) <= 1e-9 and _rel(a, ref[1]) <= 1e-9 and _rel(gc, ref[3]) <= 1e-9, key
        for k in ref[2]:
            assert float(ref[2][k].abs().max()) > 0, k
            assert _rel(g[k], ref[2][k]) <= 1e-9, (key, k, _rel(g[k], ref[2][k]))
    t = scene_tensors(scene)
    with pytest.raises(ValueError, match="n_labels=6"):
        _render(t, scene, backend="cpu", labels=labels + 1, n_labels=6)


def test_render_without_gradient_is_the_render_with_it():
    # with a gradient wanted the cpu forward also keeps each pair's exp(-sigma) for the backward: the render
    # is the same floats either way
    scene = random_scene(n=300, n_cams=2, width=40, height=30, seed=15, d=3)
    with torch.no_grad():
        r0, a0, _ = _render(scene_tensors(scene), scene, render_mode="RGB+ED", backend="cpu")
    r1, a1, _ = _render(scene_tensors(scene, requires_grad=True), scene, render_mode="RGB+ED", backend="cpu")
    assert r1.requires_grad and float(a0.amax()) > 0.5
    assert torch.equal(r0, r1.detach()) and torch.equal(a0, a1.detach())


def test_label_channels_placed_by_the_kernels_are_the_appended_ones():
    # rasterize_cpu(labels_at=a) returns the label channels before feature a: the same floats, render and
    # gradients, as appending them (labels_at=None) and moving them there with torch
    from dsg_env.splat._cpu import rasterize_cpu
    from dsg_env.splat._cpu_project import project_cpu

    scene = random_scene(n=300, n_cams=2, width=40, height=30, seed=14, d=4)
    labels = torch.arange(300) % 5 - 1
    outs = []
    for at in (None, 2):
        t = scene_tensors(scene, requires_grad=True)
        proj = project_cpu(t["means"], t["quats"], t["scales"], t["opacities"], t["viewmats"], t["Ks"], 40, 30)
        cols = t["colors"][None].expand(2, -1, -1)
        render, alphas, _ = rasterize_cpu(proj, cols, 40, 30, labels=labels, n_labels=4, labels_at=at)
        if at is None:
            render = torch.cat([render[..., :2], render[..., 4:], render[..., 2:4]], dim=-1)
        g = torch.Generator().manual_seed(3)
        ((render * torch.randn(render.shape, generator=g, dtype=DT)).sum() + alphas.sum()).backward()
        outs.append((render.detach(), {k: v.grad for k, v in t.items() if v.requires_grad}))
    assert float(outs[0][0][..., 2:6].amax()) > 0.5
    assert torch.equal(outs[0][0], outs[1][0])
    for k in outs[0][1]:
        assert torch.equal(outs[0][1][k], outs[1][1][k]), k
    with pytest.raises(ValueError, match="labels_at"):
        rasterize_cpu(proj, cols, 40, 30, labels=labels, n_labels=4, labels_at=5)


@pytest.mark.parametrize("backend", CPU_BACKENDS)
@pytest.mark.parametrize("n_cams", [1, 2])
def test_gradcheck_every_parameter(backend, n_cams):
    scene = random_scene(n=5, n_cams=n_cams, width=8, height=6, seed=4)
    base = scene_tensors(scene)
    for name in ["means", "quats", "scales", "opacities", "colors", "viewmats"]:
        def f(x, name=name):
            t = dict(base)
            t[name] = x
            r, a, _ = _render(t, scene, render_mode="RGB+ED", backend=backend, truncate=False)
            return r, a

        x = base[name].clone().requires_grad_()
        assert torch.autograd.gradcheck(f, (x,), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True), name


@pytest.mark.parametrize("backend", CPU_BACKENDS)
@pytest.mark.parametrize("n_cams", [1, 2])
def test_gradcheck_pose_increment(backend, n_cams):
    scene = random_scene(n=6, n_cams=n_cams, width=8, height=6, seed=7)
    t = scene_tensors(scene)

    def f(xi):
        vm = apply_pose_delta(t["viewmats"], xi)
        r, a, _ = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"], vm, t["Ks"],
                                scene["width"], scene["height"], render_mode="RGB+ED", backend=backend,
                                truncate=False)
        return r, a

    xi = (0.01 * torch.randn(n_cams, 6, dtype=DT, generator=torch.Generator().manual_seed(1))).requires_grad_()
    assert torch.autograd.gradcheck(f, (xi,), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


def test_pose_descent_recovers_shifted_camera():
    """Change detection's use: optimise a pose increment through the renderer to match a target."""
    scene = random_scene(n=60, n_cams=1, width=32, height=24, seed=9)
    t = scene_tensors(scene)
    xi_true = torch.tensor([0.03, -0.02, 0.0, 0.0, 0.02, 0.0], dtype=DT)
    with torch.no_grad():
        target, _, _ = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"],
                                     apply_pose_delta(t["viewmats"], xi_true), t["Ks"], 32, 24, backend="cpu")
    xi = torch.zeros(6, dtype=DT, requires_grad=True)
    opt = torch.optim.Adam([xi], lr=3e-3)
    losses = []
    for _ in range(60):
        render, _, _ = rasterization(t["means"], t["quats"], t["scales"], t["opacities"], t["colors"],
                                     apply_pose_delta(t["viewmats"], xi), t["Ks"], 32, 24, backend="cpu")
        loss = (render - target).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.1 * losses[0]
    assert float((xi.detach() - xi_true).norm()) < 0.5 * float(xi_true.norm())


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_alpha_clamp_and_early_stop(backend):
    """Three opaque Gaussians on one pixel centre: alpha clamps at 0.99; the third would bring T below
    1e-4 and is cut (truncate=False keeps it)."""
    f = 10.0
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.1], [0.0, 0.0, 2.2]], dtype=DT)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 3, dtype=DT)
    scales = torch.full((3, 3), 0.3, dtype=DT)
    opac = torch.ones(3, dtype=DT)
    colors = torch.eye(3, dtype=DT)
    K = torch.tensor([[[f, 0, 5.5], [0, f, 5.5], [0, 0, 1]]], dtype=DT)
    view = torch.eye(4, dtype=DT)[None]
    r, a, _ = rasterization(means, quats, scales, opac, colors, view, K, 10, 10, backend=backend)
    assert abs(float(a[0, 5, 5, 0]) - 0.9999) < 1e-12 and float(r[0, 5, 5, 2]) == 0.0
    assert abs(float(r[0, 5, 5, 0]) - 0.99) < 1e-12 and abs(float(r[0, 5, 5, 1]) - 0.0099) < 1e-12
    r, a, _ = rasterization(means, quats, scales, opac, colors, view, K, 10, 10, backend=backend,
                            truncate=False)
    assert abs(float(a[0, 5, 5, 0]) - 0.999999) < 1e-12 and float(r[0, 5, 5, 2]) > 0.0


def test_tile_size_does_not_change_the_render():
    scene = random_scene(n=200, n_cams=2, width=37, height=23, seed=3)
    t = scene_tensors(scene)
    ref, ref_a, meta = _render(t, scene, backend="cpu", tile_size=16)
    for ts in (1, 4, 7, 64):
        r, a, m = _render(t, scene, backend="cpu", tile_size=ts)
        assert float((r - ref).abs().max()) < 1e-12 and float((a - ref_a).abs().max()) < 1e-12
    assert meta["n_isects"] > 0


def test_per_camera_colors_and_auto_backend():
    scene = random_scene(n=50, n_cams=2, seed=8)
    t = scene_tensors(scene)
    per_cam = torch.stack([t["colors"], 1.0 - t["colors"]])
    t2 = dict(t, colors=per_cam)
    r, _, meta = _render(t2, scene)  # auto on CPU tensors -> cpu kernels
    assert meta["backend"] == "cpu"
    r0, _, _ = _render(t, scene, backend="torch")
    r1, _, _ = _render(dict(t, colors=1.0 - t["colors"]), scene, backend="torch")
    assert float((r[0] - r0[0]).abs().max()) < 1e-10 and float((r[1] - r1[1]).abs().max()) < 1e-10


@pytest.mark.parametrize("backend", CPU_BACKENDS)
def test_unnormalised_quats_are_normalised(backend):
    scene = random_scene(n=30, seed=1)
    t = scene_tensors(scene)
    r0, _, _ = _render(t, scene, backend=backend)
    scale = torch.linspace(0.1, 7.0, 30, dtype=DT)[:, None]
    r1, _, _ = _render(dict(t, quats=t["quats"] * scale), scene, backend=backend)
    assert float((r0 - r1).abs().max()) < 1e-12


@pytest.mark.parametrize("backend", CPU_BACKENDS)
@pytest.mark.parametrize("mode", ["RGB", "RGB+ED", "ED"])
def test_empty_and_behind_camera_render_background(backend, mode):
    scene = random_scene(n=20, n_cams=2, seed=2)
    bg = torch.tensor([[0.1, 0.2, 0.3], [1.0, 0.0, 0.5]], dtype=DT)
    empty = {k: v[:0] if k in ("means", "quats", "scales", "opacities", "colors") else v
             for k, v in scene_tensors(scene).items()}
    behind = scene_tensors(scene)
    behind["means"] = torch.cat([behind["means"][:, :2], -behind["means"][:, 2:].abs()], dim=1)
    for t in (empty, behind):
        for v in t.values():
            v.requires_grad_(v.is_floating_point() and v.numel() > 0 and v is not t["Ks"])
        render, alphas, meta = _render(t, scene, backgrounds=bg, render_mode=mode, backend=backend)
        assert float(alphas.detach().abs().max()) == 0.0
        if mode != "ED":
            assert torch.equal(render[..., :3], bg[:, None, None, :].expand(2, 14, 20, 3))
        if mode != "RGB":
            assert float(render[..., -1].detach().abs().max()) == 0.0
        assert meta["radii"].shape == (2, t["means"].shape[0]) and not bool((meta["radii"] > 0).any())
        render.sum().backward()  # gradients exist (zero) and nothing crashes
        if t["means"].numel():
            assert float(t["means"].grad.abs().max()) == 0.0


def test_bad_input_is_rejected_with_clear_messages():
    scene = random_scene(n=10, n_cams=1)
    t = scene_tensors(scene)

    def call(**over):
        return _render(dict(t, **over), scene, backend="cpu")

    bad_shapes = {
        "means": torch.zeros(10, 2, dtype=DT),
        "quats": torch.zeros(10, 3, dtype=DT),
        "scales": torch.zeros(9, 3, dtype=DT),
        "opacities": torch.zeros(10, 1, dtype=DT),
        "colors": torch.zeros(11, 3, dtype=DT),
        "viewmats": torch.zeros(1, 3, 4, dtype=DT),
        "Ks": torch.zeros(2, 3, 3, dtype=DT),
    }
    for name, bad in bad_shapes.items():
        with pytest.raises(AssertionError, match=name):
            call(**{name: bad})
    nan_means = t["means"].clone()
    nan_means[3, 1] = float("nan")
    with pytest.raises(ValueError, match="means contains NaN"):
        call(means=nan_means)
    zero_q = t["quats"].clone()
    zero_q[2] = 0
    with pytest.raises(ValueError, match="zero-norm"):
        call(quats=zero_q)
    with pytest.raises(ValueError, match="scales"):
        call(scales=-t["scales"])
    with pytest.raises(ValueError, match="opacities"):
        call(opacities=t["opacities"] + 1.0)
    with pytest.raises(AssertionError, match="dtype"):
        call(colors=t["colors"].float())
    with pytest.raises(AssertionError, match="render_mode"):
        _render(t, scene, render_mode="RGBD")
    with pytest.raises(AssertionError, match="backend"):
        _render(t, scene, backend="warp")
    with pytest.raises(AssertionError, match="backgrounds"):
        _render(t, scene, backgrounds=torch.zeros(1, 4, dtype=DT))
    if not torch.cuda.is_available():
        with pytest.raises((ValueError, ImportError), match="gsplat"):
            _render(t, scene, backend="gsplat")
