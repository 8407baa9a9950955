"""The project's one scene-graph type: :class:`SceneGraph`, a thin class over a networkx ``MultiDiGraph``.

Nodes are objects keyed by a string object id (AI2-THOR style ``Type|+x.xx|+y.yy|+z.zz`` for the
simulator, ``label|instance`` for 3RScan). Edges are spatial relations ``(subject, object,
key=predicate)`` with the predicate from :mod:`dsg_env.graph.vocab`, a confidence and the source that
produced them (``"gt"``, ``"geometric"``, ``"llm:<model>"`` ...). The DSG pipeline, the evaluation and
the environment all produce or consume this type; ``.nx`` exposes the underlying graph.

Node-link JSON schema (``schema_version`` 1), written by :meth:`SceneGraph.to_json` / :meth:`save`::

    {
      "schema": "dsg-env/scene-graph",        # constant, identifies the file kind
      "schema_version": 1,                    # int; readers refuse a newer version
      "directed": true, "multigraph": true,   # networkx node-link header
      "graph": {
        "name": str,                          # free-form graph name ("" by default)
        "stage": str | null,                  # the current stage (see begin_stage)
        "history": {stage: {node_id: state}}, # per-stage states, stages in order
        "removed": [                          # removed-node history, oldest first
          {"node": <node object>, "stage": str | null, "reason": str,
           "edges": [[subject, predicate, object], ...]}],
        "vocab": {"version": int, "predicates": [...], ...},   # vocab.as_dict() at write time
        "meta": {...}                         # free-form JSON-able extras
      },
      "nodes": [{                             # sorted by id
        "id": str,
        "label": str,                         # category name
        "state": "stable" | "appeared" | "missing",
        "centroid": [x, y, z] | null,         # world frame, metres
        "box": {"min": [x, y, z], "max": [x, y, z]} | null,   # world AABB
        "n_obs": int,                         # observation count (>= 0)
        "first_seen": int | null,             # first keyframe index that observed it
        "last_seen": int | null,              # last keyframe index that observed it
        "feature": [float, ...] | null,       # optional feature vector (e.g. CLIP)
        "attrs": {...}                        # free-form JSON-able extras
      }, ...],
      "edges": [{                             # sorted by (source, key, target)
        "source": str,                        # subject node id (node-link convention)
        "target": str,                        # object node id
        "key": str,                           # predicate, one of vocab.PREDICATES
        "confidence": float,                  # in [0, 1]
        "provenance": str,                    # what produced it (Edge.source / the nx "source" attr)
        "attrs": {...}
      }, ...]
    }

The file loads with ``networkx.node_link_graph(data, edges="edges")`` too (nodes and edges carry
the fields above as attributes). GraphML (:meth:`SceneGraph.to_graphml`) holds scalars only, so
vectors are flattened there: ``centroid_x..z``, ``box_min_x..z``, ``box_max_x..z``, ``feature_0..D-1``;
``None`` values are left out and ``attrs`` entries that are not scalars are JSON strings.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from dsg_env.geometry import AABB
from dsg_env.graph import vocab
from dsg_env.graph.state import NODE_STATES, NodeState
from dsg_env.io import jsonable, write_text_atomic

__all__ = [
    "NODE_STATES",
    "NodeState",
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "Edge",
    "GraphDiff",
    "GraphFormatError",
    "ObjectNode",
    "RemovedNode",
    "SceneGraph",
]

SCHEMA_NAME = "dsg-env/scene-graph"
SCHEMA_VERSION = 1
_NODE_FIELDS = ("label", "state", "centroid", "box", "n_obs", "first_seen", "last_seen", "feature", "attrs")


class GraphFormatError(ValueError):
    """A scene-graph file or dict that cannot be read; the message names the file and the problem."""


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
@dataclass
class ObjectNode:
    """A snapshot of one node (changing it does not change the graph; use ``update_node``).

    Attributes:
        id: object id.
        label: category name.
        state: ``stable`` / ``appeared`` / ``missing``.
        centroid: ``[3]`` float64 world position (metres) or None.
        box: world-frame :class:`AABB` or None.
        n_obs: number of observations that supported the object.
        first_seen / last_seen: keyframe indices or None.
        feature: ``[D]`` float32 feature vector or None.
        attrs: free-form JSON-able extras.
    """

    id: str
    label: str
    state: NodeState = NodeState.STABLE
    centroid: np.ndarray | None = None
    box: AABB | None = None
    n_obs: int = 0
    first_seen: int | None = None
    last_seen: int | None = None
    feature: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "label": self.label,
            "state": self.state,
            "centroid": None if self.centroid is None else [float(v) for v in self.centroid],
            "box": None if self.box is None else self.box.to_dict(),
            "n_obs": int(self.n_obs),
            "first_seen": self.first_seen,
            "last_seen": self.last_seen,
            "feature": None if self.feature is None else [float(v) for v in self.feature],
            "attrs": jsonable(self.attrs),
        }


@dataclass(frozen=True)
class Edge:
    """One relation: ``subject <predicate> object`` with its confidence and producer."""

    subject: str
    predicate: str
    object: str
    confidence: float = 1.0
    source: str = "gt"
    attrs: dict = field(default_factory=dict, compare=False, hash=False)

    @property
    def triple(self) -> tuple[str, str, str]:
        return (self.subject, self.predicate, self.object)


@dataclass
class RemovedNode:
    """A node removed from the graph: its last snapshot, the stage, why, and the edges it took along."""

    node: ObjectNode
    stage: str | None
    reason: str
    edges: list[tuple[str, str, str]]


@dataclass
class GraphDiff:
    """What changed from an old graph to a new one (``old.diff(new)``).

    Attributes:
        added_nodes: ids only in the new graph (sorted).
        removed_nodes: ids only in the old graph (sorted).
        moved_nodes: id -> centroid distance (m) for ids in both that moved more than the threshold.
        state_changes: id -> (old state, new state) for ids in both whose state differs.
        added_edges / removed_edges: ``(subject, predicate, object)`` triples (sorted).
        changed_edges: triples in both whose confidence or source differs (sorted).
    """

    added_nodes: list[str] = field(default_factory=list)
    removed_nodes: list[str] = field(default_factory=list)
    moved_nodes: dict[str, float] = field(default_factory=dict)
    state_changes: dict[str, tuple[str, str]] = field(default_factory=dict)
    added_edges: list[tuple[str, str, str]] = field(default_factory=list)
    removed_edges: list[tuple[str, str, str]] = field(default_factory=list)
    changed_edges: list[tuple[str, str, str]] = field(default_factory=list)

    @property
    def is_empty(self) -> bool:
        return not (self.added_nodes or self.removed_nodes or self.moved_nodes or self.state_changes
                    or self.added_edges or self.removed_edges or self.changed_edges)

    def to_dict(self) -> dict:
        return {
            "added_nodes": list(self.added_nodes),
            "removed_nodes": list(self.removed_nodes),
            "moved_nodes": dict(self.moved_nodes),
            "state_changes": {k: list(v) for k, v in self.state_changes.items()},
            "added_edges": [list(t) for t in self.added_edges],
            "removed_edges": [list(t) for t in self.removed_edges],
            "changed_edges": [list(t) for t in self.changed_edges],
        }

    def summary(self) -> str:
        return (f"+{len(self.added_nodes)} nodes, -{len(self.removed_nodes)} nodes, "
                f"{len(self.moved_nodes)} moved, {len(self.state_changes)} state changes, "
                f"+{len(self.added_edges)} edges, -{len(self.removed_edges)} edges, "
                f"{len(self.changed_edges)} changed edges")


# ---------------------------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------------------------
def _check_id(node_id: Any, what: str = "node id") -> str:
    if not isinstance(node_id, str):
        raise TypeError(f"{what} must be a str, got {type(node_id).__name__} {node_id!r}")
    if not node_id:
        raise ValueError(f"{what} must not be empty")
    return node_id


def _check_state(state: Any) -> NodeState:
    return NodeState.parse(state)


def _vec3(v: Any, name: str) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise ValueError(f"{name} must have 3 values, got shape {np.shape(v)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf: {a.tolist()}")
    return a


def _box(v: Any, name: str) -> AABB | None:
    if v is None or isinstance(v, AABB):
        return v
    if isinstance(v, dict):
        return AABB.from_dict(v)
    a = np.asarray(v, dtype=np.float64)
    if a.shape == (2, 3):
        return AABB(a[0], a[1])
    raise ValueError(f"{name} must be an AABB, a {{'min', 'max'}} dict or a [2, 3] array, got {type(v).__name__}")


def _feature(v: Any, name: str) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=np.float32).reshape(-1)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def _opt_int(v: Any, name: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not float(v).is_integer():
        raise ValueError(f"{name} must be an integer, got {v!r}")
    return int(v)


def _canonical(d: dict) -> str:
    """One string per node-link content (sorted keys; floats by repr, so NaN compares equal)."""
    return json.dumps(d, sort_keys=True, default=str, allow_nan=True)


# ---------------------------------------------------------------------------------------------
# The scene graph
# ---------------------------------------------------------------------------------------------
class SceneGraph:
    """Objects and their spatial relations, on a networkx ``MultiDiGraph``.

    Node attributes in ``.nx``: ``label, state, centroid ([3] float64 or None), box (AABB or None),
    n_obs, first_seen, last_seen, feature ([D] float32 or None), attrs``. Edge ``(subject, object,
    key=predicate)`` attributes: ``confidence, source, attrs``. Edit through the methods (they
    validate); read ``.nx`` freely.

    Stages: :meth:`begin_stage` starts a named stage (``"stage1"``, ``"rescan"``...); from then on
    every node's state is tracked per stage in :attr:`history`, and removals record the stage.

    Example:
        >>> g = SceneGraph()
        >>> g.add_node("Mug|1", "Mug", centroid=[1, 0, 0.9])
        >>> g.add_node("Table|1", "DiningTable", centroid=[1, 0, 0.4])
        >>> g.add_edge("Mug|1", "on", "Table|1", confidence=0.9, source="geometric")
        >>> g.edges()
        [('Mug|1', 'on', 'Table|1')]
    """

    def __init__(self, name: str = "", meta: dict | None = None):
        self._g = nx.MultiDiGraph()
        self.name = str(name)
        self.meta: dict = dict(meta or {})
        self._stage: str | None = None
        self._history: dict[str, dict[str, str]] = {}
        self._removed: list[RemovedNode] = []

    # -- networkx access ----------------------------------------------------------------------
    @property
    def nx(self) -> nx.MultiDiGraph:
        """The underlying ``networkx.MultiDiGraph`` (read it freely; edit through SceneGraph)."""
        return self._g

    def __len__(self) -> int:
        return self._g.number_of_nodes()

    def __contains__(self, node_id: object) -> bool:
        return node_id in self._g

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(self._g.nodes))

    def __repr__(self) -> str:
        return (f"SceneGraph(name={self.name!r}, nodes={len(self)}, edges={self._g.number_of_edges()}, "
                f"stage={self._stage!r})")

    def __eq__(self, other: object) -> bool:
        """Structural equality: the same node-link content (:meth:`to_json`: nodes, edges, stages,
        history, removed nodes, meta), NaNs equal to NaNs. Graphs are mutable, so not hashable."""
        if not isinstance(other, SceneGraph):
            return NotImplemented
        if self is other:
            return True
        return _canonical(self.to_json()) == _canonical(other.to_json())

    __hash__ = None  # type: ignore[assignment]

    @property
    def num_edges(self) -> int:
        return self._g.number_of_edges()

    # -- nodes --------------------------------------------------------------------------------
    def add_node(
        self,
        node_id: str,
        label: str,
        *,
        state: NodeState = NodeState.STABLE,
        centroid=None,
        box=None,
        n_obs: int = 0,
        first_seen: int | None = None,
        last_seen: int | None = None,
        feature=None,
        attrs: dict | None = None,
    ) -> None:
        """Add an object node.

        Args:
            node_id: unique object id (str).
            label: category name.
            state: ``stable`` / ``appeared`` / ``missing``.
            centroid: ``[3]`` world position; defaults to the box centre when a box is given.
            box: :class:`AABB`, ``{"min", "max"}`` dict or ``[2, 3]`` array (world frame).
            n_obs: observation count (>= 0).
            first_seen, last_seen: keyframe indices (``first_seen <= last_seen``).
            feature: optional ``[D]`` feature vector.
            attrs: free-form extras.

        Raises:
            ValueError: the id exists already (use :meth:`update_node`) or a field is invalid.
        """
        node_id = _check_id(node_id)
        if node_id in self._g:
            raise ValueError(f"node {node_id!r} already exists (use update_node to change it)")
        data = self._validated(node_id, {"label": label, "state": state, "centroid": centroid, "box": box,
                                         "n_obs": n_obs, "first_seen": first_seen, "last_seen": last_seen,
                                         "feature": feature, "attrs": dict(attrs or {})})
        self._g.add_node(node_id, **data)
        self._track(node_id)

    def update_node(self, node_id: str, **fields) -> None:
        """Change fields of an existing node (the names of :meth:`add_node`'s keyword arguments).

        ``attrs`` given here is merged into the node's attrs. Giving a ``box`` without a ``centroid``
        moves the centroid to the new box centre.
        """
        node_id = self._require(node_id)
        unknown = set(fields) - set(_NODE_FIELDS)
        if unknown:
            raise ValueError(f"update_node({node_id!r}): unknown field(s) {sorted(unknown)}; "
                             f"known: {list(_NODE_FIELDS)}")
        cur = dict(self._g.nodes[node_id])
        if "attrs" in fields:
            fields = dict(fields)
            fields["attrs"] = {**cur.get("attrs", {}), **dict(fields["attrs"] or {})}
        if "box" in fields and "centroid" not in fields and fields["box"] is not None:
            cur["centroid"] = None  # recomputed from the new box
        cur.update(fields)
        self._g.nodes[node_id].update(self._validated(node_id, cur))
        self._track(node_id)

    def remove_node(self, node_id: str, reason: str = "") -> RemovedNode:
        """Remove a node and its edges; the snapshot goes to :attr:`removed_nodes`.

        Returns:
            The :class:`RemovedNode` record.
        """
        node_id = self._require(node_id)
        snap = self.node(node_id)
        edges = [t for t in self.edges() if t[0] == node_id or t[2] == node_id]
        self._g.remove_node(node_id)
        rec = RemovedNode(node=snap, stage=self._stage, reason=str(reason), edges=edges)
        self._removed.append(rec)
        if self._stage is not None:
            self._history[self._stage].pop(node_id, None)
        return rec

    def node(self, node_id: str) -> ObjectNode:
        """A snapshot :class:`ObjectNode` of one node (KeyError naming the id when absent)."""
        node_id = self._require(node_id)
        d = self._g.nodes[node_id]
        return ObjectNode(
            id=node_id, label=d["label"], state=d["state"],
            centroid=None if d["centroid"] is None else d["centroid"].copy(),
            box=d["box"], n_obs=d["n_obs"], first_seen=d["first_seen"], last_seen=d["last_seen"],
            feature=None if d["feature"] is None else d["feature"].copy(), attrs=copy.deepcopy(d["attrs"]),
        )

    def nodes(self, state: str | None = None, label: str | None = None) -> list[ObjectNode]:
        """All nodes sorted by id, optionally only one state and/or one label."""
        if state is not None:
            state = _check_state(state)
        out = []
        for nid in sorted(self._g.nodes):
            d = self._g.nodes[nid]
            if (state is None or d["state"] == state) and (label is None or d["label"] == label):
                out.append(self.node(nid))
        return out

    def node_ids(self) -> list[str]:
        return sorted(self._g.nodes)

    @property
    def removed_nodes(self) -> list[RemovedNode]:
        """Every removed node, oldest first (a copy)."""
        return list(self._removed)

    # -- edges --------------------------------------------------------------------------------
    def add_edge(self, subject: str, predicate: str, obj: str, *, confidence: float = 1.0,
                 source: str = "gt", attrs: dict | None = None) -> None:
        """Add (or overwrite) the relation ``subject <predicate> obj``.

        Args:
            subject, obj: existing node ids (a self-loop is refused).
            predicate: a vocabulary predicate (normalised: ``"next_to"`` -> ``"next to"``).
            confidence: in [0, 1].
            source: what produced it (``"gt"``, ``"geometric"``, ``"llm:<model>"``...).
            attrs: free-form extras.
        """
        p = vocab.check_predicate(predicate)
        for role, nid in (("subject", subject), ("object", obj)):
            _check_id(nid, f"edge {role}")
            if nid not in self._g:
                raise KeyError(f"edge ({subject!r}, {p!r}, {obj!r}): {role} node {nid!r} is not in the graph")
        if subject == obj:
            raise ValueError(f"edge ({subject!r}, {p!r}, {obj!r}) is a self-loop")
        c = float(confidence)
        if not (0.0 <= c <= 1.0):
            raise ValueError(f"edge ({subject!r}, {p!r}, {obj!r}): confidence must be in [0, 1], got {confidence}")
        if self._g.has_edge(subject, obj, key=p):
            self._g.remove_edge(subject, obj, key=p)
        self._g.add_edge(subject, obj, key=p, confidence=c, source=str(source), attrs=dict(attrs or {}))

    def remove_edge(self, subject: str, predicate: str, obj: str) -> None:
        p = vocab.check_predicate(predicate)
        if not self._g.has_edge(subject, obj, key=p):
            raise KeyError(f"no edge ({subject!r}, {p!r}, {obj!r}) in the graph")
        self._g.remove_edge(subject, obj, key=p)

    def has_edge(self, subject: str, predicate: str, obj: str) -> bool:
        return self._g.has_edge(subject, obj, key=vocab.check_predicate(predicate))

    def edge(self, subject: str, predicate: str, obj: str) -> Edge:
        p = vocab.check_predicate(predicate)
        if not self._g.has_edge(subject, obj, key=p):
            raise KeyError(f"no edge ({subject!r}, {p!r}, {obj!r}) in the graph")
        d = self._g.edges[subject, obj, p]
        return Edge(subject, p, obj, d["confidence"], d["source"], copy.deepcopy(d["attrs"]))

    def edges(self, predicate: str | None = None) -> list[tuple[str, str, str]]:
        """``(subject, predicate, object)`` triples, sorted; optionally one predicate only."""
        p = None if predicate is None else vocab.check_predicate(predicate)
        out = [(u, k, v) for u, v, k in self._g.edges(keys=True) if p is None or k == p]
        return sorted(out)

    def edge_records(self) -> list[Edge]:
        """All edges as :class:`Edge` records, sorted by triple."""
        return [self.edge(*t) for t in self.edges()]

    # -- stages -------------------------------------------------------------------------------
    def begin_stage(self, name: str) -> None:
        """Start a named stage; its record begins with every current node's state.

        Raises:
            ValueError: the name was used before.
        """
        name = str(name)
        if not name:
            raise ValueError("stage name must not be empty")
        if name in self._history:
            raise ValueError(f"stage {name!r} exists already; stages so far: {list(self._history)}")
        self._stage = name
        self._history[name] = {nid: self._g.nodes[nid]["state"] for nid in sorted(self._g.nodes)}

    @property
    def stage(self) -> str | None:
        """The current stage name (None before the first :meth:`begin_stage`)."""
        return self._stage

    @property
    def stages(self) -> list[str]:
        return list(self._history)

    @property
    def history(self) -> dict[str, dict[str, str]]:
        """``{stage: {node_id: state}}`` in stage order: each node's last state in that stage (a copy)."""
        return {s: dict(sorted(d.items())) for s, d in self._history.items()}

    def node_history(self, node_id: str) -> list[tuple[str, str]]:
        """``[(stage, state), ...]`` for the stages in which the node was present."""
        return [(s, d[node_id]) for s, d in self._history.items() if node_id in d]

    # -- comparison ---------------------------------------------------------------------------
    def diff(self, other: SceneGraph, move_threshold: float = 0.1) -> GraphDiff:
        """Changes from this (old) graph to ``other`` (new).

        Args:
            other: the newer graph.
            move_threshold: a node present in both moved when its centroid moved more than this (m).
                Nodes without a centroid in either graph never count as moved.
        """
        if not isinstance(other, SceneGraph):
            raise TypeError(f"diff needs a SceneGraph, got {type(other).__name__}")
        if move_threshold < 0:
            raise ValueError(f"move_threshold must be >= 0, got {move_threshold}")
        a, b = set(self._g.nodes), set(other._g.nodes)
        moved, states = {}, {}
        for nid in sorted(a & b):
            da, db = self._g.nodes[nid], other._g.nodes[nid]
            if da["centroid"] is not None and db["centroid"] is not None:
                d = float(np.linalg.norm(db["centroid"] - da["centroid"]))
                if d > move_threshold:
                    moved[nid] = d
            if da["state"] != db["state"]:
                states[nid] = (da["state"], db["state"])
        ea, eb = set(self.edges()), set(other.edges())
        changed = []
        for s, p, o in sorted(ea & eb):
            da, db = self._g.edges[s, o, p], other._g.edges[s, o, p]
            if da["source"] != db["source"] or abs(da["confidence"] - db["confidence"]) > 1e-9:
                changed.append((s, p, o))
        return GraphDiff(added_nodes=sorted(b - a), removed_nodes=sorted(a - b), moved_nodes=moved,
                         state_changes=states, added_edges=sorted(eb - ea), removed_edges=sorted(ea - eb),
                         changed_edges=changed)

    def copy(self) -> SceneGraph:
        """A deep copy (nodes, edges, stages, history, removed-node history)."""
        return SceneGraph.from_json(self.to_json())

    # -- serialisation ------------------------------------------------------------------------
    def to_json(self) -> dict:
        """The node-link dict of the module docstring's schema (JSON-able)."""
        nodes = [self.node(nid).to_dict() for nid in sorted(self._g.nodes)]
        edges = []
        for s, p, o in self.edges():
            d = self._g.edges[s, o, p]
            edges.append({"source": s, "target": o, "key": p, "confidence": float(d["confidence"]),
                          "provenance": d["source"], "attrs": jsonable(d["attrs"])})
        removed = [{"node": r.node.to_dict(), "stage": r.stage, "reason": r.reason,
                    "edges": [list(t) for t in r.edges]} for r in self._removed]
        return {
            "schema": SCHEMA_NAME,
            "schema_version": SCHEMA_VERSION,
            "directed": True,
            "multigraph": True,
            "graph": {"name": self.name, "stage": self._stage, "history": self.history, "removed": removed,
                      "vocab": vocab.as_dict(), "meta": jsonable(self.meta)},
            "nodes": nodes,
            "edges": edges,
        }

    @classmethod
    def from_json(cls, data: dict, source: str = "<dict>") -> SceneGraph:
        """Rebuild a graph from :meth:`to_json`'s dict.

        Args:
            data: the node-link dict.
            source: what to name in error messages (the file path when loading).

        Raises:
            GraphFormatError: naming ``source`` and the problem (wrong schema, newer version, a bad
                node or edge).
        """
        if not isinstance(data, dict):
            raise GraphFormatError(f"{source}: a scene graph must be a JSON object, got {type(data).__name__}")
        if data.get("schema") != SCHEMA_NAME:
            raise GraphFormatError(f"{source}: not a scene-graph file (schema {data.get('schema')!r}, "
                                   f"expected {SCHEMA_NAME!r})")
        ver = data.get("schema_version")
        if not isinstance(ver, int) or ver < 1 or ver > SCHEMA_VERSION:
            raise GraphFormatError(f"{source}: unsupported schema_version {ver!r} (this reader knows "
                                   f"1..{SCHEMA_VERSION})")
        for k in ("graph", "nodes", "edges"):
            if k not in data:
                raise GraphFormatError(f"{source}: missing field {k!r}")
        gd = data["graph"]
        g = cls(name=gd.get("name", ""), meta=gd.get("meta") or {})
        try:
            for i, nd in enumerate(data["nodes"]):
                try:
                    g._g.add_node(_check_id(nd["id"]), **g._validated(nd["id"], _node_fields(nd)))
                except (KeyError, TypeError, ValueError) as e:
                    raise GraphFormatError(f"{source}: node #{i} ({nd.get('id')!r}): {e}") from e
            for i, ed in enumerate(data["edges"]):
                try:
                    g.add_edge(ed["source"], ed["key"], ed["target"], confidence=ed.get("confidence", 1.0),
                               source=ed.get("provenance", "gt"), attrs=ed.get("attrs"))
                except (KeyError, TypeError, ValueError) as e:
                    raise GraphFormatError(f"{source}: edge #{i} ({ed.get('source')!r}, {ed.get('key')!r}, "
                                           f"{ed.get('target')!r}): {e}") from e
            for s, states in (gd.get("history") or {}).items():
                g._history[str(s)] = {str(k): _check_state(v) for k, v in states.items()}
            stage = gd.get("stage")
            if stage is not None and stage not in g._history:
                raise GraphFormatError(f"{source}: current stage {stage!r} is not in the history")
            g._stage = stage
            for r in gd.get("removed") or []:
                nd = r["node"]
                snap = g._validated(nd["id"], _node_fields(nd))
                g._removed.append(RemovedNode(node=ObjectNode(id=nd["id"], **snap), stage=r.get("stage"),
                                              reason=r.get("reason", ""),
                                              edges=[tuple(t) for t in r.get("edges", [])]))
        except GraphFormatError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise GraphFormatError(f"{source}: malformed scene graph: {e}") from e
        return g

    def save(self, path: str | os.PathLike) -> Path:
        """Write the node-link JSON atomically (temp file + rename). Returns the path."""
        path = Path(path)
        write_text_atomic(path, json.dumps(self.to_json(), indent=1, sort_keys=False) + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SceneGraph:
        """Read a file written by :meth:`save`.

        Raises:
            FileNotFoundError: the file does not exist.
            GraphFormatError: the JSON is corrupt or not a scene graph (message names the file).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"scene graph file not found: {path}")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise GraphFormatError(f"{path}: corrupt JSON ({e.msg} at line {e.lineno}, column {e.colno})") from e
        except UnicodeDecodeError as e:
            raise GraphFormatError(f"{path}: not UTF-8 text ({e.reason})") from e
        return cls.from_json(data, source=str(path))

    def to_graphml(self, path: str | os.PathLike) -> Path:
        """Write GraphML (scalars only: vectors flattened, see the module docstring). Returns the path."""
        path = Path(path)
        h = nx.MultiDiGraph(name=self.name, stage=self._stage or "")
        for nid in sorted(self._g.nodes):
            d = self._g.nodes[nid]
            flat: dict[str, Any] = {"label": d["label"], "state": str(d["state"]), "n_obs": int(d["n_obs"])}
            for k in ("first_seen", "last_seen"):
                if d[k] is not None:
                    flat[k] = int(d[k])
            if d["centroid"] is not None:
                flat.update({f"centroid_{a}": float(v) for a, v in zip("xyz", d["centroid"])})
            if d["box"] is not None:
                flat.update({f"box_min_{a}": float(v) for a, v in zip("xyz", d["box"].min)})
                flat.update({f"box_max_{a}": float(v) for a, v in zip("xyz", d["box"].max)})
            if d["feature"] is not None:
                flat.update({f"feature_{i}": float(v) for i, v in enumerate(d["feature"])})
            flat.update(_flat_attrs(d["attrs"]))
            h.add_node(nid, **flat)
        for s, p, o in self.edges():
            d = self._g.edges[s, o, p]
            h.add_edge(s, o, key=p, predicate=p, confidence=float(d["confidence"]), source=d["source"],
                       **_flat_attrs(d["attrs"]))
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = "\n".join(nx.generate_graphml(h, named_key_ids=True)) + "\n"
        write_text_atomic(path, buf)
        return path

    # -- internals ----------------------------------------------------------------------------
    def _require(self, node_id: str) -> str:
        _check_id(node_id)
        if node_id not in self._g:
            raise KeyError(f"node {node_id!r} is not in the graph")
        return node_id

    def _track(self, node_id: str) -> None:
        if self._stage is not None:
            self._history[self._stage][node_id] = self._g.nodes[node_id]["state"]

    @staticmethod
    def _validated(node_id: str, d: dict) -> dict:
        tag = f"node {node_id!r}"
        label = d.get("label")
        if not isinstance(label, str) or not label:
            raise ValueError(f"{tag}: label must be a non-empty str, got {label!r}")
        box = _box(d.get("box"), f"{tag}: box")
        centroid = _vec3(d.get("centroid"), f"{tag}: centroid")
        if centroid is None and box is not None:
            centroid = box.center
        n_obs = _opt_int(d.get("n_obs", 0), f"{tag}: n_obs")
        if n_obs is None or n_obs < 0:
            raise ValueError(f"{tag}: n_obs must be >= 0, got {d.get('n_obs')!r}")
        first = _opt_int(d.get("first_seen"), f"{tag}: first_seen")
        last = _opt_int(d.get("last_seen"), f"{tag}: last_seen")
        if first is not None and last is not None and last < first:
            raise ValueError(f"{tag}: last_seen {last} is before first_seen {first}")
        attrs = d.get("attrs") or {}
        if not isinstance(attrs, dict):
            raise ValueError(f"{tag}: attrs must be a dict, got {type(attrs).__name__}")
        return {"label": label, "state": _check_state(d.get("state", NodeState.STABLE)), "centroid": centroid,
                "box": box, "n_obs": n_obs, "first_seen": first, "last_seen": last,
                "feature": _feature(d.get("feature"), f"{tag}: feature"), "attrs": dict(attrs)}


def _node_fields(nd: dict) -> dict:
    return {k: nd.get(k) for k in _NODE_FIELDS if k in nd}


def _flat_attrs(attrs: dict) -> dict:
    out = {}
    for k, v in attrs.items():
        v = jsonable(v)
        key = f"attr_{k}"
        if isinstance(v, (bool, int, float, str)):
            out[key] = v
        elif v is not None:
            out[key] = json.dumps(v, sort_keys=True)
    return out

