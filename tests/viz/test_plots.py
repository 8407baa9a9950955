import numpy as np
import pytest
from matplotlib.colors import to_hex

from dsg_env.viz import save_figure
from dsg_env.viz.plots import node_metrics_figure, success_vs_accuracy_figure
from tests.viz.conftest import color_fraction, data_to_pixel, read_png

RESULTS = {
    "DSG": {"precision": 0.8, "recall": 0.7, "f1": 0.75, "mrr": 0.1},
    "ConceptGraphs": {"precision": 0.6, "recall": 0.65, "f1": 0.62, "mrr": float("nan")},
}


def _bars(ax):
    return [p for p in ax.patches if type(p).__name__ == "Rectangle"]


def test_node_metric_bars_have_the_values(tmp_path):
    fig = node_metrics_figure(RESULTS, order=["ConceptGraphs", "DSG"])
    ax = fig.axes[0]
    bars = _bars(ax)
    assert len(bars) == 7  # the NaN MRR bar is left out
    heights = sorted(round(b.get_height(), 6) for b in bars)
    assert heights == sorted([80.0, 70.0, 75.0, 10.0, 60.0, 65.0, 62.0])
    # one colour per method, legend in the given order
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["ConceptGraphs", "DSG"]
    dsg = [b for b in bars if round(b.get_height(), 6) in (80.0, 70.0, 75.0, 10.0)]
    assert len({to_hex(b.get_facecolor()) for b in dsg}) == 1
    assert [t.get_text() for t in ax.get_xticklabels()] == ["Precision", "Recall", "F1", "MRR (lower is better)"]
    img = read_png(save_figure(fig, tmp_path / "bars.png", dpi=fig.dpi))
    b = max(bars, key=lambda r: r.get_height())  # DSG precision, 80
    r, c = data_to_pixel(ax, b.get_x() + b.get_width() / 2, 35.0, img.shape[0])  # off the grid lines
    assert color_fraction(img, slice(r - 2, r + 3), slice(c - 1, c + 2), to_hex(b.get_facecolor())) == 1.0


def test_node_metric_bars_bad_input():
    with pytest.raises(ValueError, match="empty"):
        node_metrics_figure({})
    with pytest.raises(KeyError, match="Oracle"):
        node_metrics_figure(RESULTS, order=["Oracle"])


def test_success_vs_accuracy_scatter(tmp_path):
    acc = np.array([0.2, 0.4, 0.6, 0.8, 0.3, 0.9])
    suc = np.array([0.1, 0.35, 0.5, 0.8, 0.2, 0.7])
    fig = success_vs_accuracy_figure(acc, suc, groups=["planner"] * 3 + ["ppo"] * 3, labels=list("abcdef"))
    assert fig.pearson_r == pytest.approx(np.corrcoef(acc, suc)[0, 1])
    ax = fig.axes[0]
    fit = ax.lines[0]
    slope, icpt = np.polyfit(acc, suc, 1)
    np.testing.assert_allclose(fit.get_ydata(), slope * fit.get_xdata() + icpt)
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[:2] == ["planner", "ppo"] and legend[2].startswith("fit: slope")
    assert {t.get_text() for t in ax.texts} == set("abcdef")
    img = read_png(save_figure(fig, tmp_path / "scatter.png", dpi=fig.dpi))
    for (x, y), col in (((0.2, 0.1), "#1f77b4"), ((0.9, 0.7), "#ff7f0e")):  # tab10 colours of the two groups
        r, c = data_to_pixel(ax, x, y, img.shape[0])
        assert color_fraction(img, slice(r - 1, r + 2), slice(c - 1, c + 2), col) > 0.8


def test_success_vs_accuracy_edge_cases():
    fig = success_vs_accuracy_figure([0.5, 0.5], [0.2, 0.4])
    assert np.isnan(fig.pearson_r) and len(fig.axes[0].lines) == 0  # no fit through a vertical line
    with pytest.raises(ValueError, match="same length"):
        success_vs_accuracy_figure([0.1, 0.2], [0.3])
    with pytest.raises(ValueError, match="groups"):
        success_vs_accuracy_figure([0.1, 0.2], [0.3, 0.4], groups=["a"])
    with pytest.raises(ValueError, match="finite"):
        success_vs_accuracy_figure([0.1, np.nan], [0.3, 0.4])
