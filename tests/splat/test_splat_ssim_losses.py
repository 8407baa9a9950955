"""Masked per-channel SSIM against scikit-image, its gradients, and the mapping losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from dsg_env.splat import LossConfig, depth_l1_loss, l1_loss, rendering_loss, ssim, ssim_loss, ssim_map
from dsg_env.splat.ssim import gaussian_window_1d, ssim_target


def _pair(h=32, w=41, c=3, seed=0, noise=0.2):
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, c))
    b = np.clip(a + noise * rng.standard_normal(a.shape), 0, 1)
    return a, b


def _sk(a, b, full=False):
    return structural_similarity(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
                                 data_range=1, channel_axis=-1, full=full)


def test_window_is_11_taps():
    w = gaussian_window_1d(1.5)
    assert w.numel() == 11 and abs(float(w.sum()) - 1) < 1e-6 and int(w.argmax()) == 5


@pytest.mark.parametrize("seed", [0, 1])
def test_ssim_map_equals_skimage_everywhere(seed):
    a, b = _pair(seed=seed)
    _, S = _sk(a, b, full=True)
    mine = ssim_map(torch.tensor(a), torch.tensor(b)).numpy()
    np.testing.assert_allclose(mine, S, atol=1e-10)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_precomputed_target_gives_the_same_floats(dtype):
    # ssim_target(img2) blurs the target's statistics once; the map, a masked mean and the gradient to img1
    # are then the same floats as from the image itself (the mapping fits one target over many iterations)
    a, b = _pair(h=30, w=40, seed=5)
    b = torch.tensor(b, dtype=dtype)[None].repeat(2, 1, 1, 1)
    b[1] = b[1].flip(0)
    mask = torch.zeros(2, 30, 40, dtype=torch.bool)
    mask[:, 4:20, 3:33] = True
    tgt = ssim_target(b.double(), dtype=dtype)
    outs = []
    for other in (b, tgt):
        x = torch.tensor(a, dtype=dtype)[None].repeat(2, 1, 1, 1).requires_grad_()
        full = ssim_map(x, other)
        loss = ssim_loss(x, other, mask)
        (full.square().sum() + loss).backward()
        outs.append((full.detach(), loss.detach(), x.grad))
    for u, v in zip(*outs):
        assert torch.equal(u, v)
    assert float(outs[0][2].abs().max()) > 0
    with pytest.raises(ValueError, match="sigma=1.5"):
        ssim_map(x, tgt, sigma=2.0)
    with pytest.raises(ValueError, match="same shape"):
        ssim_map(x[:1], tgt)


def test_masked_mean_matches_skimage_and_per_channel():
    a, b = _pair(seed=3)
    interior = torch.zeros(32, 41, dtype=torch.bool)
    interior[5:-5, 5:-5] = True  # skimage averages the map without a 5-pixel border
    m = _sk(a, b)
    assert abs(float(ssim(torch.tensor(a), torch.tensor(b), mask=interior)) - m) < 1e-10
    per = ssim(torch.tensor(a), torch.tensor(b), mask=interior, per_channel=True).numpy()
    for c in range(3):
        mc = structural_similarity(a[..., c], b[..., c], gaussian_weights=True, sigma=1.5,
                                   use_sample_covariance=False, data_range=1)
        assert abs(per[c] - mc) < 1e-10


def test_mask_selects_region_and_batch_dims():
    a, b = _pair(seed=4)
    b[:, :20] = a[:, :20]  # left half identical
    ta, tb = torch.tensor(a), torch.tensor(b)
    left = torch.zeros(32, 41, dtype=torch.bool)
    left[:, :12] = True
    assert float(ssim(ta, tb, mask=left)) > 0.99
    right = torch.zeros(32, 41, dtype=torch.bool)
    right[:, 26:] = True
    assert float(ssim(ta, tb, mask=right)) < 0.9
    batch = ssim(torch.stack([ta, ta]), torch.stack([tb, ta]), mask=left)
    assert batch.shape == (2,) and abs(float(batch[1]) - 1.0) < 1e-12
    assert torch.isnan(ssim(ta, tb, mask=torch.zeros(32, 41, dtype=torch.bool)))


def test_ssim_gradcheck_masked():
    a, b = _pair(h=12, w=13, c=3, seed=5)
    ta = torch.tensor(a, requires_grad=True)
    tb = torch.tensor(b)
    mask = torch.rand(12, 13, generator=torch.Generator().manual_seed(0)) > 0.4
    assert torch.autograd.gradcheck(lambda x: ssim(x, tb, mask=mask), (ta,), fast_mode=True)


def test_ssim_errors():
    with pytest.raises(ValueError, match="same shape"):
        ssim(torch.zeros(16, 16, 3), torch.zeros(16, 15, 3))
    with pytest.raises(ValueError, match="window"):
        ssim(torch.zeros(4, 16, 3), torch.zeros(4, 16, 3))
    with pytest.raises(ValueError, match="mask"):
        ssim(torch.zeros(16, 16, 3), torch.zeros(16, 16, 3), mask=torch.ones(15, 16))


def test_losses():
    g = torch.Generator().manual_seed(0)
    pred = torch.rand(2, 16, 16, 3, generator=g)
    gt = torch.rand(2, 16, 16, 3, generator=g)
    assert abs(float(l1_loss(pred, gt)) - float((pred - gt).abs().mean())) < 1e-7
    mask = torch.zeros(2, 16, 16, dtype=torch.bool)
    mask[:, 4:8, 4:8] = True
    assert abs(float(l1_loss(pred, gt, mask)) - float((pred - gt).abs()[mask].mean())) < 1e-6
    assert float(ssim_loss(gt, gt)) < 1e-6 and float(ssim_loss(pred, gt)) > 0.5
    depth = torch.rand(2, 16, 16, 1, generator=g) + 0.5
    gt_d = depth.clone()
    gt_d[0, :8] = 0.0  # invalid pixels are ignored
    gt_d[1] += 0.25
    expected = 0.25 * (16 * 16) / (16 * 16 + 8 * 16)
    assert abs(float(depth_l1_loss(depth, gt_d)) - expected) < 1e-6
    assert float(depth_l1_loss(depth, torch.zeros_like(depth))) == 0.0
    p = pred.clone().requires_grad_()
    total, parts = rendering_loss(p, gt, depth, gt_d, config=LossConfig(lambda_dssim=0.2, depth_weight=0.5))
    total.backward()
    assert abs(parts["total"] - (0.8 * parts["l1"] + 0.2 * parts["dssim"] + 0.5 * parts["depth_l1"])) < 1e-6
    assert p.grad is not None and float(p.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="shapes differ"):
        l1_loss(pred, gt[..., :2])
