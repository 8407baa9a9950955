"""Scene-graph files: the node-link JSON of :class:`~dsg_env.graph.SceneGraph` and its GraphML export.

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

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import networkx as nx

from dsg_env.graph import vocab
from dsg_env.graph.records import ObjectNode, RemovedNode
from dsg_env.graph.state import NodeState
from dsg_env.graph.validate import NODE_FIELDS, check_id, validate_node
from dsg_env.io import jsonable, write_text_atomic

if TYPE_CHECKING:
    from dsg_env.graph.scene_graph import SceneGraph

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "GraphFormatError",
    "canonical_json",
    "graph_from_json",
    "graph_to_json",
    "load_graph",
    "save_graph",
    "write_graphml",
]

SCHEMA_NAME = "dsg-env/scene-graph"
SCHEMA_VERSION = 1


class GraphFormatError(ValueError):
    """A scene-graph file or dict that cannot be read; the message names the file and the problem."""


def canonical_json(d: dict) -> str:
    """One string per node-link content (sorted keys; floats by repr, so NaN compares equal)."""
    return json.dumps(d, sort_keys=True, default=str, allow_nan=True)


def graph_to_json(g: SceneGraph) -> dict:
    """The node-link dict of the module docstring's schema (JSON-able)."""
    nodes = [g.node(nid).to_dict() for nid in g.node_ids()]
    edges = []
    for s, p, o in g.edges():
        d = g.nx.edges[s, o, p]
        edges.append({"source": s, "target": o, "key": p, "confidence": float(d["confidence"]),
                      "provenance": d["source"], "attrs": jsonable(d["attrs"])})
    removed = [{"node": r.node.to_dict(), "stage": r.stage, "reason": r.reason,
                "edges": [list(t) for t in r.edges]} for r in g.removed_nodes]
    return {
        "schema": SCHEMA_NAME,
        "schema_version": SCHEMA_VERSION,
        "directed": True,
        "multigraph": True,
        "graph": {"name": g.name, "stage": g.stage, "history": g.history, "removed": removed,
                  "vocab": vocab.as_dict(), "meta": jsonable(g.meta)},
        "nodes": nodes,
        "edges": edges,
    }


def graph_from_json(cls: type[SceneGraph], data: dict, source: str = "<dict>") -> SceneGraph:
    """Rebuild a graph of class ``cls`` from :func:`graph_to_json`'s dict.

    Args:
        data: the node-link dict.
        source: what to name in error messages (the file path when loading).

    Restores the graph's internals directly (nodes without re-tracking, the stage history, the removed
    nodes): this module is the scene graph's own reader.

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
                g._g.add_node(check_id(nd["id"]), **validate_node(nd["id"], _node_fields(nd)))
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
            g._history[str(s)] = {str(k): NodeState.parse(v) for k, v in states.items()}
        stage = gd.get("stage")
        if stage is not None and stage not in g._history:
            raise GraphFormatError(f"{source}: current stage {stage!r} is not in the history")
        g._stage = stage
        for r in gd.get("removed") or []:
            nd = r["node"]
            snap = validate_node(nd["id"], _node_fields(nd))
            g._removed.append(RemovedNode(node=ObjectNode(id=nd["id"], **snap), stage=r.get("stage"),
                                          reason=r.get("reason", ""),
                                          edges=[tuple(t) for t in r.get("edges", [])]))
    except GraphFormatError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise GraphFormatError(f"{source}: malformed scene graph: {e}") from e
    return g


def save_graph(g: SceneGraph, path: str | os.PathLike) -> Path:
    """Write the node-link JSON atomically (temp file + rename). Returns the path."""
    path = Path(path)
    write_text_atomic(path, json.dumps(graph_to_json(g), indent=1, sort_keys=False) + "\n")
    return path


def load_graph(cls: type[SceneGraph], path: str | os.PathLike) -> SceneGraph:
    """Read a file written by :func:`save_graph` into a graph of class ``cls``.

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
    return graph_from_json(cls, data, source=str(path))


def write_graphml(g: SceneGraph, path: str | os.PathLike) -> Path:
    """Write GraphML (scalars only: vectors flattened, see the module docstring). Returns the path."""
    path = Path(path)
    h = nx.MultiDiGraph(name=g.name, stage=g.stage or "")
    for nid in g.node_ids():
        d = g.nx.nodes[nid]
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
    for s, p, o in g.edges():
        d = g.nx.edges[s, o, p]
        h.add_edge(s, o, key=p, predicate=p, confidence=float(d["confidence"]), source=d["source"],
                   **_flat_attrs(d["attrs"]))
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = "\n".join(nx.generate_graphml(h, named_key_ids=True)) + "\n"
    write_text_atomic(path, buf)
    return path


def _node_fields(nd: dict) -> dict:
    return {k: nd.get(k) for k in NODE_FIELDS if k in nd}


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

