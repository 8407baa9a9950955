"""Validation of scene-graph node fields: the one check that :class:`~dsg_env.graph.SceneGraph`
edits and file reads go through (ids, vectors, boxes, counts, keyframe indices)."""

from __future__ import annotations

from typing import Any

import numpy as np

from dsg_env.geometry import AABB
from dsg_env.graph.state import NodeState

__all__ = ["NODE_FIELDS", "check_id", "validate_node"]

NODE_FIELDS = ("label", "state", "centroid", "box", "n_obs", "first_seen", "last_seen", "feature", "attrs")


def check_id(node_id: Any, what: str = "node id") -> str:
    if not isinstance(node_id, str):
        raise TypeError(f"{what} must be a str, got {type(node_id).__name__} {node_id!r}")
    if not node_id:
        raise ValueError(f"{what} must not be empty")
    return node_id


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


def validate_node(node_id: str, d: dict) -> dict:
    """The stored fields of node ``node_id`` from ``d`` (:data:`NODE_FIELDS`; the centroid defaults
    to the box centre). Raises ValueError / TypeError naming the node and the field."""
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
    return {"label": label, "state": NodeState.parse(d.get("state", NodeState.STABLE)), "centroid": centroid,
            "box": box, "n_obs": n_obs, "first_seen": first, "last_seen": last,
            "feature": _feature(d.get("feature"), f"{tag}: feature"), "attrs": dict(attrs)}
