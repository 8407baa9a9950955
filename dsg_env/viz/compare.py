"""Render-vs-observation figures: side by side with the SSIM map (the current-view check, Eq. 6),
and the optimal-viewpoint search (loss curve, current-view render vs optimal-view render, Eq. 7-13)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from dsg_env.splat.ssim import ssim_map
from dsg_env.viz.common import to_uint8_image

__all__ = ["optimal_view_figure", "ssim_comparison_figure", "ssim_image"]


def ssim_image(render, observation, sigma: float = 1.5) -> np.ndarray:
    """Per-pixel SSIM (mean over the RGB channels) of two images, ``[H, W]`` float32.

    Args:
        render, observation: ``[H, W, 3]`` uint8 or float in [0, 1] (arrays or tensors), same shape.
        sigma: Gaussian window std (``dsg_env.splat.ssim.ssim_map``).
    """
    a = to_uint8_image(render, "render")
    b = to_uint8_image(observation, "observation")
    if a.shape != b.shape:
        raise ValueError(f"render and observation must have the same shape, got {a.shape} vs {b.shape}")
    x = torch.from_numpy(a.astype(np.float32) / 255.0)
    y = torch.from_numpy(b.astype(np.float32) / 255.0)
    with torch.no_grad():
        s = ssim_map(x, y, sigma=sigma)
    return s.mean(-1).numpy().astype(np.float32)


def _mask(mask, shape, name="mask") -> np.ndarray | None:
    if mask is None:
        return None
    if hasattr(mask, "detach"):
        mask = mask.detach().cpu().numpy()
    m = np.asarray(mask).astype(bool)
    if m.shape != tuple(shape):
        raise ValueError(f"{name} must be [H, W] = {tuple(shape)}, got {m.shape}")
    return m


def ssim_comparison_figure(
    render,
    observation,
    *,
    mask=None,
    sigma: float = 1.5,
    labels: tuple[str, str] = ("render", "observation"),
    threshold: float | None = None,
    title: str = "",
    figsize=(13.0, 4.4),
) -> Figure:
    """Render | observation | SSIM map, with the (masked) mean SSIM in the map's title.

    Args:
        render, observation: ``[H, W, 3]`` uint8 or float in [0, 1], same shape.
        mask: optional ``[H, W]`` object mask: its outline is drawn on all panels and the score is
            the mean over its pixels (the paper's per-object change score, Eq. 6).
        sigma: SSIM window std.
        labels: panel titles of the two images.
        threshold: optional decision threshold written beside the score (e.g. the current-view
            stage's SSIM threshold) with the verdict ``changed`` / ``unchanged``.
        title: figure title.
        figsize: figure size.

    Returns:
        The matplotlib figure (``fig.ssim_score`` holds the score shown).
    """
    a = to_uint8_image(render, "render")
    b = to_uint8_image(observation, "observation")
    smap = ssim_image(a, b, sigma)
    m = _mask(mask, smap.shape)
    if m is not None and not m.any():
        score = float("nan")
    else:
        score = float(smap[m].mean()) if m is not None else float(smap.mean())
    fig, axes = plt.subplots(1, 3, figsize=figsize)
    for ax, im, nm in zip(axes[:2], (a, b), labels):
        ax.imshow(im)
        ax.set_title(nm)
    im = axes[2].imshow(smap, cmap="viridis", vmin=0.0, vmax=1.0)
    fig.colorbar(im, ax=axes[2], fraction=0.046, pad=0.04)
    where = "mask" if m is not None else "image"
    head = f"SSIM map\n{where} mean {score:.3f}"
    if threshold is not None:
        verdict = "unchanged" if score >= float(threshold) else "changed"
        head += f" (threshold {float(threshold):.2f}: {verdict})"
    axes[2].set_title(head)
    for ax in axes:
        if m is not None and m.any():
            ax.contour(m.astype(float), levels=[0.5], colors="red", linewidths=1.2)
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.ssim_score = score
    return fig


def optimal_view_figure(
    losses: Sequence[float],
    current_render,
    optimal_render,
    *,
    components: Mapping[str, Sequence[float]] | None = None,
    current_label: str = "current view",
    optimal_label: str = "optimal view",
    scores: tuple[float, float] | None = None,
    log_scale: bool = False,
    title: str = "",
    figsize=(14.0, 4.4),
) -> Figure:
    """Optimal-viewpoint search: loss per iteration | render at the current view | at the optimum.

    Args:
        losses: total loss per iteration (``ViewpointResult.losses``).
        current_render, optimal_render: ``[H, W, 3]`` uint8 or float in [0, 1] renders (shapes may differ).
        components: optional named loss terms per iteration (e.g. ``{"frustum": res.frustum,
            "visibility": res.vis}``), each as long as ``losses``.
        current_label, optimal_label: panel titles.
        scores: optional ``(current, optimal)`` SSIM scores written in the panel titles.
        log_scale: log y axis (positive losses only).
        title: figure title.
        figsize: figure size.

    Returns:
        The matplotlib figure.
    """
    y = np.asarray(losses, dtype=np.float64).reshape(-1)
    if y.size == 0:
        raise ValueError("losses is empty: nothing to plot")
    if not np.all(np.isfinite(y)):
        raise ValueError("losses has non-finite values")
    if log_scale and np.any(y <= 0):
        raise ValueError("log_scale needs positive losses")
    cur = to_uint8_image(current_render, "current_render")
    opt = to_uint8_image(optimal_render, "optimal_render")
    fig, axes = plt.subplots(1, 3, figsize=figsize, gridspec_kw=dict(width_ratios=[1.3, 1, 1]))
    it = np.arange(len(y))
    ax = axes[0]
    ax.plot(it, y, "-", color="black", lw=1.8, label="total")
    for k, (name, vals) in enumerate((components or {}).items()):
        v = np.asarray(vals, dtype=np.float64).reshape(-1)
        if len(v) != len(y):
            raise ValueError(f"component {name!r} has {len(v)} values, losses has {len(y)}")
        ax.plot(it, v, "--", lw=1.2, color=plt.get_cmap("tab10")(k), label=name)
    best = int(np.argmin(y))
    ax.plot(best, y[best], "o", color="#d62728", ms=7, label=f"min {y[best]:.3g} @ {best}")
    if log_scale:
        ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    ax.set_title("viewpoint optimisation")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    for a, im, nm, sc in ((axes[1], cur, current_label, None if scores is None else scores[0]),
                          (axes[2], opt, optimal_label, None if scores is None else scores[1])):
        a.imshow(im)
        a.set_title(nm if sc is None else f"{nm} (SSIM {float(sc):.3f})")
        a.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
