"""Benchmark plots: node metrics per method (bars) and task success against graph accuracy (scatter)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from dsg_env.viz.common import new_axes

__all__ = ["node_metrics_figure", "success_vs_accuracy_figure"]

NODE_METRICS = ("precision", "recall", "f1", "mrr")


def node_metrics_figure(
    results: Mapping[str, Mapping[str, float]],
    *,
    metrics: Sequence[str] = NODE_METRICS,
    scale: float = 100.0,
    errors: Mapping[str, Mapping[str, float]] | None = None,
    order: Sequence[str] | None = None,
    annotate: bool = True,
    title: str = "Node metrics",
    ax=None,
    figsize=(9.0, 4.8),
) -> Figure:
    """Grouped bars: one group per metric, one bar per method (paper Table I style).

    Args:
        results: ``{method: {metric: value}}`` as fractions (``aggregate_nodes`` output); a missing
            or NaN value leaves its bar out.
        metrics: which metrics, in order (MRR: lower is better).
        scale: multiply values (100 -> percent).
        errors: optional ``{method: {metric: std}}`` error bars (same units as ``results``).
        order: method order (default: as given).
        annotate: write the value above each bar.
        title: axes title.
        ax: draw into these axes instead of a new figure.
        figsize: size of a new figure.

    Returns:
        The matplotlib figure.
    """
    if not results:
        raise ValueError("results is empty: no methods to plot")
    methods = list(order) if order is not None else list(results)
    unknown = [m for m in methods if m not in results]
    if unknown:
        raise KeyError(f"order names methods not in results: {unknown}")
    if not metrics:
        raise ValueError("metrics is empty")
    fig, ax = new_axes(ax, figsize)
    x = np.arange(len(metrics), dtype=np.float64)
    width = 0.8 / len(methods)
    cmap = plt.get_cmap("tab10")
    for k, m in enumerate(methods):
        vals = np.array([float(results[m].get(q, np.nan)) for q in metrics]) * scale
        err = None
        if errors is not None and m in errors:
            err = np.array([float(errors[m].get(q, 0.0)) for q in metrics]) * scale
        pos = x - 0.4 + width * (k + 0.5)
        ok = np.isfinite(vals)
        ax.bar(pos[ok], vals[ok], width * 0.92, color=cmap(k % 10), label=m,
               yerr=None if err is None else err[ok], capsize=2)
        if annotate:
            for p, v in zip(pos[ok], vals[ok]):
                ax.text(p, v, f"{v:.1f}" if scale != 1 else f"{v:.2f}", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(x)
    ax.set_xticklabels([("MRR (lower is better)" if q == "mrr" else q.upper() if q == "f1" else q.capitalize())
                        for q in metrics])
    ax.set_ylabel("%" if scale == 100 else "value")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncol=min(4, len(methods)))
    ax.set_title(title)
    return fig


def success_vs_accuracy_figure(
    accuracy: Sequence[float],
    success: Sequence[float],
    *,
    labels: Sequence[str] | None = None,
    groups: Sequence[str] | None = None,
    fit: bool = True,
    xlabel: str = "scene-graph accuracy (node F1)",
    ylabel: str = "task success rate",
    title: str = "Task success vs graph accuracy",
    ax=None,
    figsize=(6.5, 5.0),
) -> Figure:
    """Scatter of task success against scene-graph accuracy, with a least-squares line and Pearson r.

    Args:
        accuracy: ``[N]`` graph accuracy per point (e.g. node F1 of the graph the agent was fed).
        success: ``[N]`` task success (rate or SPL) per point.
        labels: optional ``[N]`` point annotations.
        groups: optional ``[N]`` group names (e.g. the agent); one colour and legend entry each.
        fit: draw the least-squares line over all points (needs >= 2 distinct accuracies).
        xlabel, ylabel, title: axis texts.
        ax: draw into these axes instead of a new figure.
        figsize: size of a new figure.

    Returns:
        The matplotlib figure (``fig.pearson_r`` holds r, NaN when undefined).
    """
    x = np.asarray(accuracy, dtype=np.float64).reshape(-1)
    y = np.asarray(success, dtype=np.float64).reshape(-1)
    if len(x) != len(y):
        raise ValueError(f"accuracy and success must have the same length, got {len(x)} and {len(y)}")
    if len(x) == 0:
        raise ValueError("no points to plot")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("accuracy and success must be finite")
    for name, seq in (("labels", labels), ("groups", groups)):
        if seq is not None and len(seq) != len(x):
            raise ValueError(f"{name} must have {len(x)} entries, got {len(seq)}")
    fig, ax = new_axes(ax, figsize)
    cmap = plt.get_cmap("tab10")
    g = list(groups) if groups is not None else [""] * len(x)
    for k, name in enumerate(dict.fromkeys(g)):
        sel = np.array([gi == name for gi in g])
        ax.scatter(x[sel], y[sel], s=46, color=cmap(k % 10), edgecolors="black", linewidths=0.6, zorder=3,
                   label=name or None)
    if labels is not None:
        for xi, yi, lab in zip(x, y, labels):
            ax.annotate(str(lab), (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7)
    r = float("nan")
    if len(x) >= 2 and np.ptp(x) > 0 and np.ptp(y) > 0:
        r = float(np.corrcoef(x, y)[0, 1])
    if fit and len(x) >= 2 and np.ptp(x) > 0:
        slope, icpt = np.polyfit(x, y, 1)
        xs = np.linspace(x.min(), x.max(), 50)
        ax.plot(xs, slope * xs + icpt, "--", color="#444444", lw=1.2, zorder=2,
                label=f"fit: slope {slope:.2f}, r = {r:.2f}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[1]:
        ax.legend(fontsize=8)
    ax.set_title(title)
    fig.pearson_r = r
    return fig
