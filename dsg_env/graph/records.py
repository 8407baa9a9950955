"""The record types of a scene graph: node snapshots, edges, removed nodes and graph diffs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsg_env.geometry import AABB
from dsg_env.graph.state import NodeState
from dsg_env.io import jsonable

__all__ = ["Edge", "GraphDiff", "ObjectNode", "RemovedNode"]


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
