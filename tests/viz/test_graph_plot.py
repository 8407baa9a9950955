import numpy as np
import pytest

from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.viz import STATE_COLORS, save_figure
from dsg_env.viz.graph_plot import graph_figure, graph_layout
from tests.viz.conftest import color_fraction, data_to_pixel, read_png


def test_layouts(small_graph):
    top = graph_layout(small_graph, "topdown")
    for n in small_graph.nodes():
        np.testing.assert_allclose(top[n.id], n.centroid[:2])
    a, b = graph_layout(small_graph, "spring", seed=3), graph_layout(small_graph, "spring", seed=3)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c = graph_layout(small_graph, "spring", seed=4)
    assert any(not np.allclose(a[k], c[k]) for k in a)
    # a node without a position is placed by the spring layout, the others stay at their centroids
    small_graph.add_node("Ghost|9", "Ghost")
    mixed = graph_layout(small_graph, "topdown")
    np.testing.assert_allclose(mixed["Mug|2"], small_graph.node("Mug|2").centroid[:2])
    assert np.all(np.isfinite(mixed["Ghost|9"]))
    assert set(graph_layout(small_graph, "circular")) == set(small_graph.node_ids())
    with pytest.raises(ValueError, match="unknown layout"):
        graph_layout(small_graph, "hexagonal")


@pytest.mark.parametrize("layout", ["spring", "topdown"])
def test_nodes_are_drawn_in_state_colours_at_their_positions(small_graph, tmp_path, layout):
    fig = graph_figure(small_graph, layout=layout, node_labels="none", seed=1)
    img = read_png(save_figure(fig, tmp_path / "g.png", dpi=fig.dpi))
    ax = fig.axes[0]
    pos = graph_layout(small_graph, layout, seed=1)
    for n in small_graph.nodes():
        r, c = data_to_pixel(ax, *pos[n.id], img.shape[0])
        win = (slice(r - 3, r + 4), slice(c - 3, c + 4))
        assert color_fraction(img, *win, STATE_COLORS[n.state]) > 0.9, (layout, n.id)


def test_edge_and_node_labels(small_graph):
    fig = graph_figure(small_graph, node_labels="label")
    texts = {t.get_text() for t in fig.axes[0].texts}
    assert {"DiningTable", "Mug", "Chair", "above, on", "next to"} <= texts
    ids = {t.get_text() for t in graph_figure(small_graph, node_labels="id", edge_labels=False).axes[0].texts}
    assert {"Table|1", "Mug|2", "Chair|3"} <= ids and "next to" not in ids
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == ["stable", "appeared", "missing"]
    with pytest.raises(ValueError, match="node_labels"):
        graph_figure(small_graph, node_labels="name")


def test_empty_graph_draws():
    fig = graph_figure(SceneGraph("empty"))
    assert fig.axes[0].get_title() == "0 nodes, 0 edges"
