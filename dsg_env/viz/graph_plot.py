"""Scene-graph drawing with networkx: nodes coloured by change state, edges labelled with predicates."""

from __future__ import annotations

from collections import defaultdict

import networkx as nx
import numpy as np
from matplotlib import patches
from matplotlib.figure import Figure

from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.viz.common import STATE_COLORS, new_axes, state_color

__all__ = ["LAYOUTS", "graph_figure", "graph_layout"]

LAYOUTS = ("spring", "kamada_kawai", "circular", "topdown")


def graph_layout(graph: SceneGraph, layout: str = "spring", seed: int = 0) -> dict[str, np.ndarray]:
    """2D positions of the graph's nodes.

    Args:
        graph: the scene graph.
        layout: ``"spring"`` (seeded force layout), ``"kamada_kawai"``, ``"circular"`` or
            ``"topdown"`` (world ``(x, y)`` of the centroids; nodes without one are placed by a
            seeded spring layout around the fixed ones).
        seed: seed of the spring layout.

    Returns:
        ``{node_id: [2] position}``.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {LAYOUTS}")
    ug = nx.Graph()
    ug.add_nodes_from(graph.node_ids())
    ug.add_edges_from((s, o) for s, _, o in graph.edges())
    if len(ug) == 0:
        return {}
    if layout == "spring":
        # k above networkx's 1/sqrt(n) default: scene graphs have many small components
        pos = nx.spring_layout(ug, seed=int(seed), k=2.0 / np.sqrt(len(ug)), iterations=100)
    elif layout == "kamada_kawai":
        pos = nx.kamada_kawai_layout(ug) if len(ug) > 1 else {n: np.zeros(2) for n in ug}
    elif layout == "circular":
        pos = nx.circular_layout(ug)
    else:
        fixed = {}
        for n in graph.nodes():
            c = n.centroid if n.centroid is not None else (n.box.center if n.box is not None else None)
            if c is not None:
                fixed[n.id] = np.asarray(c, dtype=np.float64)[:2]
        if len(fixed) == len(ug):
            pos = fixed
        else:
            init = dict(fixed)
            pos = nx.spring_layout(ug, pos=init or None, fixed=list(fixed) or None, seed=int(seed))
    return {k: np.asarray(v, dtype=np.float64) for k, v in pos.items()}


def graph_figure(
    graph: SceneGraph,
    *,
    layout: str = "spring",
    seed: int = 0,
    node_labels: str = "label",
    edge_labels: bool = True,
    node_size: float | None = None,
    title: str = "",
    ax=None,
    figsize=(8.0, 6.5),
) -> Figure:
    """Draw the scene graph as a node-link diagram.

    Args:
        graph: the :class:`SceneGraph`.
        layout: see :func:`graph_layout`.
        seed: layout seed (same seed, same picture).
        node_labels: ``"label"`` (category), ``"id"`` or ``"none"``.
        edge_labels: write the predicates on the edges (several predicates between the same ordered
            pair share one label).
        node_size: marker area in points^2 (default: 700 shrinking with the node count).
        title: axes title.
        ax: draw into these axes instead of a new figure.
        figsize: size of a new figure.

    Returns:
        The matplotlib figure.
    """
    if node_labels not in ("label", "id", "none"):
        raise ValueError(f"node_labels must be 'label', 'id' or 'none', got {node_labels!r}")
    fig, ax = new_axes(ax, figsize)
    pos = graph_layout(graph, layout, seed)
    nodes = graph.nodes()
    g = nx.DiGraph()
    g.add_nodes_from(n.id for n in nodes)
    pair_preds: dict[tuple[str, str], list[str]] = defaultdict(list)
    for s, p, o in graph.edges():
        pair_preds[(s, o)].append(p)
    g.add_edges_from(pair_preds)
    ids = [n.id for n in nodes]
    if node_size is None:
        node_size = float(np.clip(9000.0 / max(1, len(ids)), 120.0, 700.0))
    if ids:
        nx.draw_networkx_nodes(g, pos, nodelist=ids, node_color=[state_color(n.state) for n in nodes],
                               node_size=node_size, edgecolors="black", linewidths=0.8, ax=ax)
        # arcs so that a <-> b pairs do not overlap
        nx.draw_networkx_edges(g, pos, ax=ax, node_size=node_size, arrows=True, arrowstyle="-|>", arrowsize=12,
                               edge_color="#555555", width=1.1, connectionstyle="arc3,rad=0.08")
        if node_labels != "none":
            lab = {n.id: (n.label if node_labels == "label" else n.id) for n in nodes}
            nx.draw_networkx_labels(g, pos, labels=lab, font_size=7, ax=ax)
        if edge_labels and pair_preds:
            el = {k: ", ".join(sorted(set(v))) for k, v in pair_preds.items()}
            nx.draw_networkx_edge_labels(g, pos, edge_labels=el, font_size=6, ax=ax, connectionstyle="arc3,rad=0.08",
                                         bbox=dict(facecolor="#f5f5dc", alpha=0.85, pad=0.3, lw=0))
        P = np.array(list(pos.values()))
        span = P.max(axis=0) - P.min(axis=0)
        span = np.maximum(span, max(0.3 * float(span.max()), 1e-3))  # collinear nodes: keep a usable box
        mid = (P.max(axis=0) + P.min(axis=0)) / 2
        ax.set_xlim(mid[0] - 0.65 * span[0], mid[0] + 0.65 * span[0])
        ax.set_ylim(mid[1] - 0.65 * span[1], mid[1] + 0.65 * span[1])
    states = {n.state for n in nodes}
    handles = [patches.Patch(fc=c, ec="black", label=s) for s, c in STATE_COLORS.items() if s in states]
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, framealpha=0.9)
    if layout == "topdown":
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    else:
        ax.set_axis_off()
    ax.set_title(title or f"{len(ids)} nodes, {graph.num_edges} edges")
    fig.tight_layout()
    return fig
