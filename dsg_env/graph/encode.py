"""Fixed-size encoding of a :class:`~dsg_env.graph.scene_graph.SceneGraph` for observations.

:class:`GraphEncoder` pads a graph into a flat ``Dict`` of numpy arrays that SB3 accepts
(``agents/extractors.py`` consumes it), with the matching ``gymnasium.spaces.Dict`` of Boxes:

- ``node_feats [MAX_N, F]`` float32, per node slot, concatenated in this order:
  1. category: one-hot over ``categories`` plus a last "unknown" column (``C + 1`` values), or the
     ``embed_dim`` values of ``embed_fn(label)`` when an embedding function is given;
  2. box centre in the agent frame (3): ``R_cw (c - t_wc)`` of the pose ``T_wc``, clipped to
     ``[-max_range, max_range]``; the node centroid when it has no box;
  3. box extent in the agent frame (3): the size of the world AABB rotated into the agent axes
     (``|R_cw| @ size``, the extent of the rotated box), clipped to ``[0, 2 max_range]``; 0 without a box;
  4. state one-hot (3): stable / appeared / missing;
  5. observation count (1): ``log1p(n_obs)``, clipped to ``log1p(max_count)``.
  So ``F = (C + 1 or embed_dim) + 10``.
- ``node_mask [MAX_N]`` float32: 1 for filled slots.
- ``edge_index [MAX_E, 2]`` int64: (subject slot, object slot) into the node slots; 0 when padded.
- ``edge_type [MAX_E]`` int64: index of the predicate in ``vocab.PREDICATES``; 0 when padded.
- ``edge_mask [MAX_E]`` float32: 1 for filled edge slots.

Order and truncation (deterministic): when the graph has more than ``MAX_N`` nodes, the ``MAX_N``
nearest to the agent position (``T_wc[:3, 3]``, by centroid distance; nodes without a position last;
ties by id) are kept; the kept nodes fill the slots sorted by id. Edges whose both ends are kept
are sorted by (subject slot, object slot, predicate index); over ``MAX_E``, the most confident are
kept (ties in that order) and then put back in that order.

Checked: ``gymnasium.utils.env_checker.check_env`` accepts this space without a warning;
SB3's ``check_env`` warns that ``node_feats`` and ``edge_index`` have an "unconventional shape"
(2-D, neither image nor vector). That warning is expected: the graph extractor reads them as 2-D.

:func:`to_gym_graph` converts the same content into a ``gymnasium.spaces.GraphInstance`` (variable
size, edge labels as predicate indices) for a wrapper exposing ``gymnasium.spaces.Graph``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from dsg_env.geometry import check_rigid
from dsg_env.graph import vocab
from dsg_env.graph.scene_graph import NODE_STATES, SceneGraph

__all__ = ["EncoderConfig", "GraphEncoder", "to_gym_graph"]


@dataclass(frozen=True)
class EncoderConfig:
    """Bounds of the encoding.

    Attributes:
        max_range: clip of agent-frame box centres (m); extents clip at twice this.
        max_count: observation counts above this saturate (feature clipped to ``log1p(max_count)``).
        include_missing: encode nodes in state ``missing`` (True: the state feature tells them apart).
    """

    max_range: float = 20.0
    max_count: int = 10_000
    include_missing: bool = True


class GraphEncoder:
    """Pads scene graphs into fixed-size arrays (see the module docstring for the layout).

    Args:
        categories: category names for the one-hot (ignored when ``embed_fn`` is given).
        max_nodes: ``MAX_N`` node slots (> 0).
        max_edges: ``MAX_E`` edge slots (> 0).
        embed_fn: optional ``label -> [embed_dim]`` embedding instead of the one-hot.
        embed_dim: length of ``embed_fn``'s output (required with ``embed_fn``).
        config: bounds (:class:`EncoderConfig`).

    Example:
        >>> enc = GraphEncoder(["Mug", "DiningTable"], max_nodes=32, max_edges=64)
        >>> obs = enc.encode(graph, T_wc)  # doctest: +SKIP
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
        self.embed_fn = embed_fn
        if embed_fn is not None:
            if embed_dim is None or int(embed_dim) <= 0:
                raise ValueError("embed_fn needs a positive embed_dim")
            self.categories: tuple[str, ...] = tuple(categories or ())
            self.cat_dim = int(embed_dim)
        else:
            if not categories:
                raise ValueError("give a non-empty category list (or an embed_fn with embed_dim)")
            cats = tuple(str(c) for c in categories)
            if len(set(cats)) != len(cats):
                raise ValueError(f"categories contain duplicates: {cats}")
            self.categories = cats
            self.cat_dim = len(cats) + 1  # + "unknown"
        self._cat_index = {c: i for i, c in enumerate(self.categories)}
        self._embed_cache: dict[str, np.ndarray] = {}
        self.feature_dim = self.cat_dim + 10
        # Column offsets of the feature blocks.
        self.slices = {
            "category": slice(0, self.cat_dim),
            "center": slice(self.cat_dim, self.cat_dim + 3),
            "extent": slice(self.cat_dim + 3, self.cat_dim + 6),
            "state": slice(self.cat_dim + 6, self.cat_dim + 9),
            "count": slice(self.cat_dim + 9, self.cat_dim + 10),
        }

    # -- spaces -------------------------------------------------------------------------------
    def _feat_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = float(self.config.max_range)
        lo = np.zeros(self.feature_dim, np.float32)
        hi = np.ones(self.feature_dim, np.float32)
        if self.embed_fn is not None:
            lo[self.slices["category"]], hi[self.slices["category"]] = -np.inf, np.inf
        lo[self.slices["center"]], hi[self.slices["center"]] = -r, r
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

    def select_nodes(self, graph: SceneGraph, T_wc: np.ndarray) -> list[str]:
        """The node ids that get slots, in slot order (the truncation policy of the module docstring)."""
        nodes = graph.nx.nodes
        ids = [nid for nid, st in nodes(data="state") if self.config.include_missing or st != "missing"]
        if len(ids) > self.max_nodes:
            pos = np.asarray(T_wc, dtype=np.float64)[:3, 3]
            cents = [nodes[nid]["centroid"] for nid in ids]
            dist = np.array([np.inf if c is None else 0.0 for c in cents])
            have = np.isfinite(dist)
            if have.any():
                dist[have] = np.linalg.norm(np.stack([c for c in cents if c is not None]) - pos, axis=1)
            order = sorted(range(len(ids)), key=lambda i: (dist[i], ids[i]))
            ids = [ids[i] for i in order[: self.max_nodes]]
        return sorted(ids)

    def _node_features(self, graph: SceneGraph, ids: list[str], T_wc: np.ndarray) -> np.ndarray:
        R_cw = T_wc[:3, :3].T
        t = T_wc[:3, 3]
        r = float(self.config.max_range)
        n = len(ids)
        feats = np.zeros((n, self.feature_dim), np.float32)
        centers = np.zeros((n, 3))
        has_c = np.zeros(n, bool)
        sizes = np.zeros((n, 3))
        counts = np.zeros(n)
        for i, nid in enumerate(ids):
            d = graph.nx.nodes[nid]
            feats[i, self.slices["category"]] = self.category_vector(d["label"])
            box = d["box"]
            c = box.center if box is not None else d["centroid"]
            if c is not None:
                centers[i], has_c[i] = c, True
            if box is not None:
                sizes[i] = box.size
            feats[i, self.cat_dim + 6 + NODE_STATES.index(d["state"])] = 1.0
            counts[i] = d["n_obs"]
        local = (centers - t) @ R_cw.T
        feats[:, self.slices["center"]] = np.where(has_c[:, None], np.clip(local, -r, r), 0.0)
        feats[:, self.slices["extent"]] = np.clip(sizes @ np.abs(R_cw).T, 0.0, 2 * r)
        feats[:, self.cat_dim + 9] = np.minimum(np.log1p(counts), np.log1p(self.config.max_count))
        return feats

    def _edges(self, graph: SceneGraph, ids: list[str]) -> np.ndarray:
        """``[K, 3]`` int64 (subject slot, object slot, predicate index) after the truncation policy."""
        slot = {nid: i for i, nid in enumerate(ids)}
        pidx = {p: i for i, p in enumerate(vocab.PREDICATES)}
        rows, conf = [], []
        for s, o, p, c in graph.nx.edges(keys=True, data="confidence"):
            if s in slot and o in slot:
                rows.append((slot[s], slot[o], pidx[p]))
                conf.append(c)
        if not rows:
            return np.zeros((0, 3), np.int64)
        arr = np.asarray(rows, np.int64)
        order = np.lexsort((arr[:, 2], arr[:, 1], arr[:, 0]))
        arr, conf = arr[order], np.asarray(conf, np.float64)[order]
        if len(arr) > self.max_edges:
            keep = np.argsort(-conf, kind="stable")[: self.max_edges]
            arr = arr[np.sort(keep)]
        return arr

    def encode(self, graph: SceneGraph, T_wc: np.ndarray) -> dict[str, np.ndarray]:
        """Pad ``graph`` into the arrays of :meth:`observation_space`.

        Args:
            graph: the scene graph.
            T_wc: ``[4, 4]`` agent (camera) pose, camera-to-world.

        Returns:
            ``{"node_feats": [MAX_N, F] float32, "node_mask": [MAX_N] float32, "edge_index":
            [MAX_E, 2] int64, "edge_type": [MAX_E] int64, "edge_mask": [MAX_E] float32}``.
        """
        if not isinstance(graph, SceneGraph):
            raise TypeError(f"encode needs a SceneGraph, got {type(graph).__name__}")
        T_wc = check_rigid(T_wc, name="agent pose T_wc")
        ids = self.select_nodes(graph, T_wc)
        N, E = self.max_nodes, self.max_edges
        out = {
            "node_feats": np.zeros((N, self.feature_dim), np.float32),
            "node_mask": np.zeros(N, np.float32),
            "edge_index": np.zeros((E, 2), np.int64),
            "edge_type": np.zeros(E, np.int64),
            "edge_mask": np.zeros(E, np.float32),
        }
        if ids:
            out["node_feats"][: len(ids)] = self._node_features(graph, ids, T_wc)
            out["node_mask"][: len(ids)] = 1.0
        e = self._edges(graph, ids)
        out["edge_index"][: len(e)] = e[:, :2]
        out["edge_type"][: len(e)] = e[:, 2]
        out["edge_mask"][: len(e)] = 1.0
        return out

    def slot_ids(self, graph: SceneGraph, T_wc: np.ndarray) -> list[str]:
        """The node id of each filled slot of :meth:`encode` (to map a slot back to the graph)."""
        return self.select_nodes(graph, check_rigid(T_wc, name="agent pose T_wc"))


def to_gym_graph(graph: SceneGraph, encoder: GraphEncoder, T_wc: np.ndarray) -> spaces.GraphInstance:
    """The graph as a ``gymnasium.spaces.GraphInstance`` (same features and truncation as ``encode``).

    Returns:
        ``GraphInstance(nodes [N, F] float32, edges [E] int64 predicate indices, edge_links [E, 2]
        int64)`` with ``N <= MAX_N``, ``E <= MAX_E``; it belongs to ``encoder.gym_graph_space()``.
    """
    T_wc = check_rigid(T_wc, name="agent pose T_wc")
    ids = encoder.select_nodes(graph, T_wc)
    nodes = encoder._node_features(graph, ids, T_wc) if ids else np.zeros((0, encoder.feature_dim), np.float32)
    e = encoder._edges(graph, ids)
    return spaces.GraphInstance(nodes=nodes, edges=e[:, 2].copy(), edge_links=e[:, :2].copy())
