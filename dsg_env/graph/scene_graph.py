"""The project's one scene-graph type: :class:`SceneGraph`, a thin class over a networkx ``MultiDiGraph``.

Nodes are objects keyed by a string object id (AI2-THOR style ``Type|+x.xx|+y.yy|+z.zz`` for the
simulator, ``label|instance`` for 3RScan). Edges are spatial relations ``(subject, object,
key=predicate)`` with the predicate from :mod:`dsg_env.graph.vocab`, a confidence and the source that
produced them (``"gt"``, ``"geometric"``, ``"llm:<model>"`` ...). The DSG pipeline, the evaluation and
the environment all produce or consume this type; ``.nx`` exposes the underlying graph.

Beside it: the node states (:mod:`.states`), the record types (:mod:`.records`), the field checks
(:mod:`.validate`) and the files, node-link JSON and GraphML, with their schema (:mod:`.io`).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterator
from pathlib import Path

import networkx as nx
import numpy as np

from dsg_env.graph import vocab
from dsg_env.graph.io import (
    SCHEMA_NAME,
    SCHEMA_VERSION,
    GraphFormatError,
    canonical_json,
    graph_from_json,
    graph_to_json,
    load_graph,
    save_graph,
    write_graphml,
)
from dsg_env.graph.records import Edge, GraphDiff, ObjectNode, RemovedNode
from dsg_env.graph.state import NODE_STATES, NodeState
from dsg_env.graph.validate import NODE_FIELDS, check_id, validate_node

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
        return canonical_json(self.to_json()) == canonical_json(other.to_json())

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
        node_id = check_id(node_id)
        if node_id in self._g:
            raise ValueError(f"node {node_id!r} already exists (use update_node to change it)")
        data = validate_node(node_id, {"label": label, "state": state, "centroid": centroid, "box": box,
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
        unknown = set(fields) - set(NODE_FIELDS)
        if unknown:
            raise ValueError(f"update_node({node_id!r}): unknown field(s) {sorted(unknown)}; "
                             f"known: {list(NODE_FIELDS)}")
        cur = dict(self._g.nodes[node_id])
        if "attrs" in fields:
            fields = dict(fields)
            fields["attrs"] = {**cur.get("attrs", {}), **dict(fields["attrs"] or {})}
        if "box" in fields and "centroid" not in fields and fields["box"] is not None:
            cur["centroid"] = None  # recomputed from the new box
        cur.update(fields)
        self._g.nodes[node_id].update(validate_node(node_id, cur))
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
            state = NodeState.parse(state)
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
            check_id(nid, f"edge {role}")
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


    # -- serialisation (:mod:`dsg_env.graph.io`) ---------------------------------------------
    def to_json(self) -> dict:
        """The node-link dict of :mod:`dsg_env.graph.io`'s schema (JSON-able)."""
        return graph_to_json(self)

    @classmethod
    def from_json(cls, data: dict, source: str = "<dict>") -> SceneGraph:
        """Rebuild a graph from :meth:`to_json`'s dict (:func:`~dsg_env.graph.io.graph_from_json`).

        Raises:
            GraphFormatError: naming ``source`` and the problem.
        """
        return graph_from_json(cls, data, source)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the node-link JSON atomically (temp file + rename). Returns the path."""
        return save_graph(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SceneGraph:
        """Read a file written by :meth:`save` (FileNotFoundError, or GraphFormatError naming the file)."""
        return load_graph(cls, path)

    def to_graphml(self, path: str | os.PathLike) -> Path:
        """Write GraphML (scalars only: vectors flattened, see :mod:`dsg_env.graph.io`). Returns the path."""
        return write_graphml(self, path)

    # -- internals ----------------------------------------------------------------------------
    def _require(self, node_id: str) -> str:
        check_id(node_id)
        if node_id not in self._g:
            raise KeyError(f"node {node_id!r} is not in the graph")
        return node_id

    def _track(self, node_id: str) -> None:
        if self._stage is not None:
            self._history[self._stage][node_id] = self._g.nodes[node_id]["state"]
