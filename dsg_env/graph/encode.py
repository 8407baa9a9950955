"""Fixed-size encoding of a :class:`~dsg_env.graph.scene_graph.SceneGraph` for observations.

:class:`GraphEncoder` pads a graph into a flat ``Dict`` of numpy arrays that SB3 accepts
(``agents/extractors.py`` consumes it), with the matching ``gymnasium.spaces.Dict`` of Boxes:

- ``node_feats [MAX_N, F]`` float32, per node slot, concatenated in this order (the names of the
  columns are :attr:`GraphEncoder.feature_names`, the blocks :attr:`GraphEncoder.slices`):
  1. ``category``: one-hot over ``categories`` plus a last "unknown" column (``C + 1`` values,
     ``category=<name>``), or the ``embed_dim`` values of ``embed_fn(label)`` (``embed_<i>``);
  2. ``goal`` (1): 1 when the node's label is the goal category given to :meth:`GraphEncoder.encode`;
  3. ``position`` of the box centre (the node centroid when it has no box; all 0 when it has neither),
     in the frame ``EncoderConfig.frame`` names:

     - ``"egocentric"`` (default, 4): ``distance`` (horizontal, m, clipped to ``max_range``),
       ``bearing_cos``, ``bearing_sin`` of the angle from the agent's heading (the camera's forward
       axis projected on the floor) to the node, counter-clockwise (positive = to the left; z is up),
       and ``height`` (node z minus camera z, m);
     - ``"camera"`` (3): ``x_cam, y_cam, z_cam`` = ``R_cw (c - t_wc)`` of the pose ``T_wc`` (OpenCV
       axes: x right, y down, z forward), clipped to ``[-max_range, max_range]``;
     - ``"world"`` (3): ``x, y, z`` in the world frame (z up), clipped likewise; pair it with the
       env's ``pose`` observation;
  4. ``extent`` (3) of the world AABB, expressed in the same axes (``|R| @ size``, the extent of the
     rotated box): egocentric ``extent_forward, extent_left, extent_up``; camera
     ``extent_x_cam, extent_y_cam, extent_z_cam``; world ``extent_x, extent_y, extent_z``; clipped to
     ``[0, 2 max_range]``; 0 without a box;
  5. ``state`` one-hot (3): ``state=stable`` / ``state=appeared`` / ``state=missing``;
  6. ``log_count`` (1): ``log1p(n_obs)``, clipped to ``log1p(max_count)``.

  So ``F = (C + 1 or embed_dim) + 1 + (4 or 3) + 7``.
- ``node_mask [MAX_N]`` float32: 1 for filled slots.
- ``edge_index [MAX_E, 2]`` int64: (subject slot, object slot) into the node slots; 0 when padded.
- ``edge_type [MAX_E]`` int64: index of the predicate in ``vocab.PREDICATES``; 0 when padded.
- ``edge_mask [MAX_E]`` float32: 1 for filled edge slots.

Order and truncation (deterministic): when the graph has more than ``MAX_N`` nodes, the ``MAX_N``
nearest to the agent position (``T_wc[:3, 3]``, by centroid distance; nodes without a position last;
ties by id) are kept; the kept nodes fill the slots sorted by id. Edges whose both ends are kept
are sorted by (subject slot, object slot, predicate index); over ``MAX_E``, the most confident are
kept (ties in that order) and then put back in that order.

The pose-independent part of a graph (labels, boxes, states, edges) is :meth:`GraphEncoder.tabulate`'d
once into a :class:`NodeTable`; :meth:`GraphEncoder.encode` accepts that table so that an env whose
graph did not change re-encodes only the pose-dependent columns.

Checked: ``gymnasium.utils.env_checker.check_env`` accepts this space without a warning;
SB3's ``check_env`` warns that ``node_feats`` and ``edge_index`` have an "unconventional shape"
(2-D, neither image nor vector). That warning is expected: the graph extractor reads them as 2-D.

:func:`to_gym_graph` converts the same content into a ``gymnasium.spaces.GraphInstance`` (variable
size, edge labels as predicate indices) for a wrapper exposing ``gymnasium.spaces.Graph``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from gymnasium import spaces

from dsg_env.geometry import check_rigid
from dsg_env.graph import vocab
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NODE_STATES, NodeState

__all__ = ["FRAMES", "EncoderConfig", "GraphEncoder", "NodeTable", "to_gym_graph"]

#: ``EncoderConfig.frame`` values -> names of the position and extent columns.
FRAMES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "egocentric": (("distance", "bearing_cos", "bearing_sin", "height"),
                   ("extent_forward", "extent_left", "extent_up")),
    "camera": (("x_cam", "y_cam", "z_cam"), ("extent_x_cam", "extent_y_cam", "extent_z_cam")),
    "world": (("x", "y", "z"), ("extent_x", "extent_y", "extent_z")),
}


@dataclass(frozen=True)
class EncoderConfig:
    """Bounds and frame of the encoding.

    Attributes:
        max_range: clip of positions and distances (m); extents clip at twice this.
        max_count: observation counts above this saturate (feature clipped to ``log1p(max_count)``).
        include_missing: encode nodes in state ``missing`` (True: the state feature tells them apart).
        frame: ``"egocentric"`` (distance, bearing, height from the agent: what a policy needs to
            steer to a node), ``"camera"`` (3-D camera frame) or ``"world"`` (see the module docstring).
    """

    max_range: float = 20.0
    max_count: int = 10_000
    include_missing: bool = True
    frame: str = "egocentric"


@dataclass(frozen=True)
class NodeTable:
    """The pose-independent arrays of a graph's encodable nodes (sorted by id) and edges."""

    ids: tuple[str, ...]
    labels: tuple[str, ...]
    category: np.ndarray  # [n, cat_dim]
    position: np.ndarray  # [n, 3] box centre or centroid (world)
    has_position: np.ndarray  # [n] bool
    centroid: np.ndarray  # [n, 3] the truncation's distance point
    has_centroid: np.ndarray  # [n] bool
    size: np.ndarray  # [n, 3] world AABB size (0 without a box)
    state: np.ndarray  # [n] index into NODE_STATES
    log_count: np.ndarray  # [n]
    edges: np.ndarray  # [k, 3] (subject row, object row, predicate index)
    edge_conf: np.ndarray  # [k]
    # GraphEncoder._edges when every row has a slot (n <= MAX_N): pose-independent, so built once
    # per table (it was ~0.3 ms of every env step); None: not built
    all_slot_edges: np.ndarray | None = None


class GraphEncoder:
    """Pads scene graphs into fixed-size arrays (see the module docstring for the layout).

    Args:
        categories: category names for the one-hot (ignored when ``embed_fn`` is given).
        max_nodes: ``MAX_N`` node slots (> 0).
        max_edges: ``MAX_E`` edge slots (> 0).
        embed_fn: optional ``label -> [embed_dim]`` embedding instead of the one-hot.
        embed_dim: length of ``embed_fn``'s output (required with ``embed_fn``).
        config: bounds and frame (:class:`EncoderConfig`).

    Example:
        >>> enc = GraphEncoder(["Mug", "DiningTable"], max_nodes=32, max_edges=64)
        >>> obs = enc.encode(graph, T_wc, goal="Mug")  # doctest: +SKIP
        >>> enc.observation_space().contains(obs)  # doctest: +SKIP
        True
    """

    def __init__(
        self,
        categories: Sequence[str] | None,
        max_nodes: int,
        max_edges: int,
        embed_fn: Callable[[str], np.ndarray] | None = None,
        embed_dim: int | None = None,
        config: EncoderConfig | None = None,
    ):
        if int(max_nodes) <= 0 or int(max_edges) <= 0:
            raise ValueError(f"max_nodes and max_edges must be positive, got {max_nodes}, {max_edges}")
        self.max_nodes, self.max_edges = int(max_nodes), int(max_edges)
        self.config = config or EncoderConfig()
        if self.config.max_range <= 0 or self.config.max_count < 1:
            raise ValueError(f"bad EncoderConfig {self.config}")
        if self.config.frame not in FRAMES:
            raise ValueError(f"EncoderConfig.frame must be one of {list(FRAMES)}, got {self.config.frame!r}")
        self.embed_fn = embed_fn
        if embed_fn is not None:
            if embed_dim is None or int(embed_dim) <= 0:
                raise ValueError("embed_fn needs a positive embed_dim")
            self.categories: tuple[str, ...] = tuple(categories or ())
            self.cat_dim = int(embed_dim)
            cat_names = [f"embed_{i}" for i in range(self.cat_dim)]
        else:
            if not categories:
                raise ValueError("give a non-empty category list (or an embed_fn with embed_dim)")
            cats = tuple(str(c) for c in categories)
            if len(set(cats)) != len(cats):
                raise ValueError(f"categories contain duplicates: {cats}")
            self.categories = cats
            self.cat_dim = len(cats) + 1  # + "unknown"
            cat_names = [f"category={c}" for c in cats] + ["category=unknown"]
        self._cat_index = {c: i for i, c in enumerate(self.categories)}
        self._embed_cache: dict[str, np.ndarray] = {}
        pos_names, ext_names = FRAMES[self.config.frame]
        blocks = [("category", cat_names), ("goal", ["goal"]), ("position", list(pos_names)),
                  ("extent", list(ext_names)), ("state", [f"state={s}" for s in NODE_STATES]),
                  ("count", ["log_count"])]
        #: column offsets of the feature blocks.
        self.slices: dict[str, slice] = {}
        names: list[str] = []
        for key, cols in blocks:
            self.slices[key] = slice(len(names), len(names) + len(cols))
            names += cols
        #: the name of every ``node_feats`` column, in order.
        self.feature_names: tuple[str, ...] = tuple(names)
        self.feature_dim = len(names)

    # -- spaces -------------------------------------------------------------------------------
    def _feat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = float(self.config.max_range)
        lo = np.zeros(self.feature_dim, np.float32)
        hi = np.ones(self.feature_dim, np.float32)
        if self.embed_fn is not None:
            lo[self.slices["category"]], hi[self.slices["category"]] = -np.inf, np.inf
        p = self.slices["position"].start
        if self.config.frame == "egocentric":
            hi[p] = r  # distance
            lo[p + 1: p + 3] = -1.0  # bearing cos, sin
            lo[p + 3], hi[p + 3] = -r, r  # height
        else:
            lo[self.slices["position"]], hi[self.slices["position"]] = -r, r
        hi[self.slices["extent"]] = 2 * r
        hi[self.slices["count"]] = np.log1p(self.config.max_count)
        return lo, hi

    def observation_space(self) -> spaces.Dict:
        """The ``gymnasium.spaces.Dict`` of Boxes that :meth:`encode` fills."""
        lo, hi = self._feat_bounds()
        N, E = self.max_nodes, self.max_edges
        return spaces.Dict({
            "node_feats": spaces.Box(np.tile(lo, (N, 1)), np.tile(hi, (N, 1)), dtype=np.float32),
            "node_mask": spaces.Box(0.0, 1.0, shape=(N,), dtype=np.float32),
            "edge_index": spaces.Box(0, N - 1, shape=(E, 2), dtype=np.int64),
            "edge_type": spaces.Box(0, len(vocab.PREDICATES) - 1, shape=(E,), dtype=np.int64),
            "edge_mask": spaces.Box(0.0, 1.0, shape=(E,), dtype=np.float32),
        })

    def gym_graph_space(self) -> spaces.Graph:
        """The ``gymnasium.spaces.Graph`` that :func:`to_gym_graph` samples belong to."""
        lo, hi = self._feat_bounds()
        return spaces.Graph(node_space=spaces.Box(lo, hi, dtype=np.float32),
                            edge_space=spaces.Discrete(len(vocab.PREDICATES)))

    # -- encoding -----------------------------------------------------------------------------
    def category_vector(self, label: str) -> np.ndarray:
        """``[cat_dim]`` float32: the one-hot (last column = unknown) or the embedding of ``label``."""
        if self.embed_fn is not None:
            if label not in self._embed_cache:
                v = np.asarray(self.embed_fn(label), dtype=np.float32).reshape(-1)
                if v.shape != (self.cat_dim,):
                    raise ValueError(f"embed_fn({label!r}) returned shape {v.shape}, expected ({self.cat_dim},)")
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"embed_fn({label!r}) returned NaN or inf")
                self._embed_cache[label] = v
            return self._embed_cache[label]
        v = np.zeros(self.cat_dim, np.float32)
        v[self._cat_index.get(label, self.cat_dim - 1)] = 1.0
        return v

    def tabulate(self, graph: SceneGraph) -> NodeTable:
        """The pose-independent arrays of ``graph`` (valid until the graph changes)."""
        if not isinstance(graph, SceneGraph):
            raise TypeError(f"encode needs a SceneGraph, got {type(graph).__name__}")
        nodes = graph.nx.nodes
        ids = sorted(nid for nid, st in nodes(data="state") if self.config.include_missing or st != NodeState.MISSING)
        n = len(ids)
        cat = np.zeros((n, self.cat_dim), np.float32)
        pos, cen, size = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        has_p, has_c = np.zeros(n, bool), np.zeros(n, bool)
        state, counts = np.zeros(n, np.int64), np.zeros(n)
        labels = []
        for i, nid in enumerate(ids):
            d = nodes[nid]
            labels.append(d["label"])
            cat[i] = self.category_vector(d["label"])
            box, c = d["box"], d["centroid"]
            if c is not None:
                cen[i], has_c[i] = c, True
            p = box.center if box is not None else c
            if p is not None:
                pos[i], has_p[i] = p, True
            if box is not None:
                size[i] = box.size
            state[i] = NODE_STATES.index(d["state"])
            counts[i] = d["n_obs"]
        row = {nid: i for i, nid in enumerate(ids)}
        pidx = {p: i for i, p in enumerate(vocab.PREDICATES)}
        rows, conf = [], []
        for s, o, p, c in graph.nx.edges(keys=True, data="confidence"):
            if s in row and o in row:
                rows.append((row[s], row[o], pidx[p]))
                conf.append(c)
        edges = np.asarray(rows, np.int64).reshape(-1, 3)
        table = NodeTable(tuple(ids), tuple(labels), cat, pos, has_p, cen, has_c, size, state,
                          np.minimum(np.log1p(counts), np.log1p(self.config.max_count)), edges,
                          np.asarray(conf, np.float64))
        if n <= self.max_nodes:
            table = replace(table, all_slot_edges=self._edges(table, np.arange(n)))
        return table

    def _select(self, table: NodeTable, T_wc: np.ndarray) -> np.ndarray:
        """Row indices of ``table`` that get slots, in slot order (the truncation policy)."""
        n = len(table.ids)
        if n <= self.max_nodes:
            return np.arange(n)
        dist = np.where(table.has_centroid, np.linalg.norm(table.centroid - T_wc[:3, 3], axis=1), np.inf)
        order = sorted(range(n), key=lambda i: (dist[i], table.ids[i]))
        return np.sort(np.asarray(order[: self.max_nodes]))  # ids are sorted, so rows sort like ids

    def select_nodes(self, graph: SceneGraph, T_wc: np.ndarray) -> list[str]:
        """The node ids that get slots, in slot order (the truncation policy of the module docstring)."""
        table = self.tabulate(graph)
        return [table.ids[i] for i in self._select(table, np.asarray(T_wc, np.float64))]

    def _positions(self, table: NodeTable, rows: np.ndarray, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``([n, P] position columns, [n, 3] extent columns)`` of ``rows`` in the configured frame."""
        r = float(self.config.max_range)
        p, has, size = table.position[rows], table.has_position[rows], table.size[rows]
        t = T_wc[:3, 3]
        frame = self.config.frame
        if frame == "egocentric":
            fwd = T_wc[:2, 2]
            if np.linalg.norm(fwd) < 1e-6:  # looking straight down: image-up is the heading
                fwd = -T_wc[:2, 1]
            fwd = fwd / np.linalg.norm(fwd)
            left = np.array([-fwd[1], fwd[0]])
            d = p[:, :2] - t[:2]
            dist = np.linalg.norm(d, axis=1)
            safe = np.maximum(dist, 1e-9)
            cos = np.where(dist > 1e-9, d @ fwd / safe, 1.0)
            sin = np.where(dist > 1e-9, d @ left / safe, 0.0)
            pos = np.stack([np.minimum(dist, r), cos, sin, np.clip(p[:, 2] - t[2], -r, r)], axis=1)
            R = np.array([[fwd[0], fwd[1], 0.0], [left[0], left[1], 0.0], [0.0, 0.0, 1.0]])
        elif frame == "camera":
            R = T_wc[:3, :3].T
            pos = np.clip((p - t) @ R.T, -r, r)
        else:
            R = np.eye(3)
            pos = np.clip(p, -r, r)
        ext = np.clip(size @ np.abs(R).T, 0.0, 2 * r)
        return np.where(has[:, None], pos, 0.0), ext

    def _features(self, table: NodeTable, rows: np.ndarray, T_wc: np.ndarray, goal: str | None) -> np.ndarray:
        feats = np.zeros((len(rows), self.feature_dim), np.float32)
        if not len(rows):
            return feats
        feats[:, self.slices["category"]] = table.category[rows]
        if goal is not None:
            feats[:, self.slices["goal"].start] = [table.labels[i] == goal for i in rows]
        pos, ext = self._positions(table, rows, T_wc)
        feats[:, self.slices["position"]] = pos
        feats[:, self.slices["extent"]] = ext
        feats[np.arange(len(rows)), self.slices["state"].start + table.state[rows]] = 1.0
        feats[:, self.slices["count"].start] = table.log_count[rows]
        return feats

    def _edges(self, table: NodeTable, rows: np.ndarray) -> np.ndarray:
        """``[K, 3]`` int64 (subject slot, object slot, predicate index) after the truncation policy."""
        if table.all_slot_edges is not None and len(rows) == len(table.ids):
            return table.all_slot_edges
        if not len(table.edges):
            return np.zeros((0, 3), np.int64)
        slot = np.full(len(table.ids), -1, np.int64)
        slot[rows] = np.arange(len(rows))
        arr = np.column_stack([slot[table.edges[:, 0]], slot[table.edges[:, 1]], table.edges[:, 2]])
        keep = (arr[:, 0] >= 0) & (arr[:, 1] >= 0)
        arr, conf = arr[keep], table.edge_conf[keep]
        order = np.lexsort((arr[:, 2], arr[:, 1], arr[:, 0]))
        arr, conf = arr[order], conf[order]
        if len(arr) > self.max_edges:
            keep = np.argsort(-conf, kind="stable")[: self.max_edges]
            arr = arr[np.sort(keep)]
        return arr

    def encode(self, graph: SceneGraph, T_wc: np.ndarray, goal: str | None = None,
               table: NodeTable | None = None) -> dict[str, np.ndarray]:
        """Pad ``graph`` into the arrays of :meth:`observation_space`.

        Args:
            graph: the scene graph.
            T_wc: ``[4, 4]`` agent (camera) pose, camera-to-world.
            goal: the goal category (sets the ``goal`` column of its nodes); None: the column is 0.
            table: ``self.tabulate(graph)`` when the caller keeps it (a graph that did not change).

        Returns:
            ``{"node_feats": [MAX_N, F] float32, "node_mask": [MAX_N] float32, "edge_index":
            [MAX_E, 2] int64, "edge_type": [MAX_E] int64, "edge_mask": [MAX_E] float32}``.
        """
        T_wc = check_rigid(T_wc, name="agent pose T_wc")
        table = table if table is not None else self.tabulate(graph)
        rows = self._select(table, T_wc)
        N, E = self.max_nodes, self.max_edges
        out = {
            "node_feats": np.zeros((N, self.feature_dim), np.float32),
            "node_mask": np.zeros(N, np.float32),
            "edge_index": np.zeros((E, 2), np.int64),
            "edge_type": np.zeros(E, np.int64),
            "edge_mask": np.zeros(E, np.float32),
        }
        out["node_feats"][: len(rows)] = self._features(table, rows, T_wc, goal)
        out["node_mask"][: len(rows)] = 1.0
        e = self._edges(table, rows)
        out["edge_index"][: len(e)] = e[:, :2]
        out["edge_type"][: len(e)] = e[:, 2]
        out["edge_mask"][: len(e)] = 1.0
        return out

    def slot_ids(self, graph: SceneGraph, T_wc: np.ndarray) -> list[str]:
        """The node id of each filled slot of :meth:`encode` (to map a slot back to the graph)."""
        return self.select_nodes(graph, check_rigid(T_wc, name="agent pose T_wc"))


def to_gym_graph(graph: SceneGraph, encoder: GraphEncoder, T_wc: np.ndarray,
                 goal: str | None = None) -> spaces.GraphInstance:
    """The graph as a ``gymnasium.spaces.GraphInstance`` (same features and truncation as ``encode``).

    Returns:
        ``GraphInstance(nodes [N, F] float32, edges [E] int64 predicate indices, edge_links [E, 2]
        int64)`` with ``N <= MAX_N``, ``E <= MAX_E``; it belongs to ``encoder.gym_graph_space()``.
    """
    T_wc = check_rigid(T_wc, name="agent pose T_wc")
    table = encoder.tabulate(graph)
    rows = encoder._select(table, T_wc)
    e = encoder._edges(table, rows)
    return spaces.GraphInstance(nodes=encoder._features(table, rows, T_wc, goal), edges=e[:, 2].copy(),
                                edge_links=e[:, :2].copy())
