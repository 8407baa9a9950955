import numpy as np
import pytest
import torch

from dsg_env.viz import save_figure
from dsg_env.viz.compare import optimal_view_figure, ssim_comparison_figure, ssim_image
from tests.viz.conftest import color_fraction, read_png


def _images(seed=0):
    rng = np.random.default_rng(seed)
    base = rng.integers(40, 215, size=(48, 64, 3)).astype(np.uint8)
    obs = base.copy()
    obs[10:26, 30:50] = 255 - obs[10:26, 30:50]  # a "moved object": inverted block
    mask = np.zeros((48, 64), bool)
    mask[10:26, 30:50] = True
    return base, obs, mask


def test_ssim_image_is_low_only_where_images_differ():
    a, b, mask = _images()
    s = ssim_image(a, b)
    assert s.shape == a.shape[:2] and s.dtype == np.float32
    np.testing.assert_allclose(ssim_image(a, a), 1.0, atol=1e-5)
    assert s[14:22, 34:46].mean() < 0.2  # inside the changed block
    assert s[35:, :20].mean() > 0.99  # far from it
    # float input in [0, 1] and tensors give the same map
    np.testing.assert_allclose(ssim_image(torch.from_numpy(a / 255.0), b.astype(np.float32) / 255.0), s, atol=1e-5)


def test_ssim_figure_scores_and_verdicts(tmp_path):
    a, b, mask = _images()
    s = ssim_image(a, b)
    fig = ssim_comparison_figure(a, b, mask=mask, threshold=0.8)
    assert fig.ssim_score == pytest.approx(float(s[mask].mean()), abs=1e-6)
    assert "changed" in fig.axes[2].get_title() and "unchanged" not in fig.axes[2].get_title()
    calm = np.zeros_like(mask)
    calm[35:, :20] = True
    fig2 = ssim_comparison_figure(a, b, mask=calm, threshold=0.8)
    assert fig2.ssim_score > 0.99 and "unchanged" in fig2.axes[2].get_title()
    np.testing.assert_array_equal(fig.axes[0].images[0].get_array(), a)
    np.testing.assert_array_equal(fig.axes[1].images[0].get_array(), b)
    img = read_png(save_figure(fig, tmp_path / "ssim.png", dpi=fig.dpi))
    W = img.shape[1]
    # the SSIM panel (right third) shows the low-SSIM block in viridis' dark purple, the left two don't
    dark = "#440154"
    assert color_fraction(img, slice(None), slice(2 * W // 3, W), dark, tol=30) > 0.003
    assert color_fraction(img, slice(None), slice(0, W // 3), dark, tol=30) == 0.0
    empty = ssim_comparison_figure(a, b, mask=np.zeros_like(mask))
    assert np.isnan(empty.ssim_score)


def test_ssim_figure_bad_input():
    a, b, mask = _images()
    with pytest.raises(ValueError, match="same shape"):
        ssim_comparison_figure(a, b[:, :-1])
    with pytest.raises(ValueError, match="mask"):
        ssim_comparison_figure(a, b, mask=mask[:, :-1])
    with pytest.raises(ValueError, match="uint8 or float"):
        ssim_comparison_figure(a.astype(np.int32), b)


def test_optimal_view_figure(tmp_path):
    losses = [3.0, 2.0, 1.2, 0.7, 0.9]
    red = np.zeros((30, 40, 3), np.uint8)
    red[..., 0] = 255
    blue = np.zeros((30, 40, 3), np.float32)
    blue[..., 2] = 1.0
    fig = optimal_view_figure(losses, red, blue, components={"frustum": [2, 1, 0.6, 0.3, 0.5]}, scores=(0.41, 0.93))
    ax = fig.axes[0]
    np.testing.assert_allclose(ax.lines[0].get_ydata(), losses)
    np.testing.assert_allclose(ax.lines[1].get_ydata(), [2, 1, 0.6, 0.3, 0.5])
    best = ax.lines[2]
    assert best.get_xdata()[0] == 3 and best.get_ydata()[0] == pytest.approx(0.7)
    assert "0.410" in fig.axes[1].get_title() and "0.930" in fig.axes[2].get_title()
    img = read_png(save_figure(fig, tmp_path / "opt.png", dpi=fig.dpi))
    W = img.shape[1]
    mid, right = slice(int(W * 0.45), int(W * 0.7)), slice(int(W * 0.75), W)
    assert color_fraction(img, slice(None), mid, "#ff0000", tol=3) > 0.1
    assert color_fraction(img, slice(None), right, "#0000ff", tol=3) > 0.1
    assert color_fraction(img, slice(None), mid, "#0000ff", tol=3) == 0.0
    with pytest.raises(ValueError, match="component"):
        optimal_view_figure(losses, red, red, components={"vis": [1.0]})
    with pytest.raises(ValueError, match="empty"):
        optimal_view_figure([], red, red)
    with pytest.raises(ValueError, match="positive"):
        optimal_view_figure([1.0, 0.0], red, red, log_scale=True)
