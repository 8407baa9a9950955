"""SceneGraph: validation, stages, diff, node-link JSON round trip, GraphML."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsg_env.geometry import AABB
from dsg_env.graph import GraphFormatError, SceneGraph
from dsg_env.graph.scene_graph import SCHEMA_VERSION


def kitchen() -> SceneGraph:
    g = SceneGraph(name="kitchen", meta={"seed": 3})
    g.begin_stage("stage1")
    g.add_node("DiningTable|+1.00|+0.00|+0.40", "DiningTable", box=AABB([0.5, -0.5, 0.0], [1.5, 0.5, 0.8]),
               n_obs=12, first_seen=0, last_seen=40, feature=np.linspace(-1, 1, 8))
    g.add_node("Mug|+1.00|+0.00|+0.85", "Mug", box=AABB([0.95, -0.05, 0.8], [1.05, 0.05, 0.9]), n_obs=5,
               first_seen=3, last_seen=30, attrs={"color": "red", "tags": ["cup", 2]})
    g.add_node("Apple|+1.20|+0.10|+0.84", "Apple", centroid=[1.2, 0.1, 0.84], n_obs=2)
    g.add_edge("Mug|+1.00|+0.00|+0.85", "on", "DiningTable|+1.00|+0.00|+0.40", confidence=0.9, source="gt")
    g.add_edge("Apple|+1.20|+0.10|+0.84", "on", "DiningTable|+1.00|+0.00|+0.40", confidence=1.0, source="gt")
    g.add_edge("Apple|+1.20|+0.10|+0.84", "next_to", "Mug|+1.00|+0.00|+0.85", confidence=0.6,
               source="llm:qwen3-vl")
    return g


MUG, TABLE, APPLE = "Mug|+1.00|+0.00|+0.85", "DiningTable|+1.00|+0.00|+0.40", "Apple|+1.20|+0.10|+0.84"


def test_nodes_and_edges_basic():
    g = kitchen()
    assert len(g) == 3 and g.num_edges == 3
    assert [n.id for n in g.nodes()] == sorted([MUG, TABLE, APPLE])
    mug = g.node(MUG)
    np.testing.assert_allclose(mug.centroid, [1.0, 0.0, 0.85])  # box centre when no centroid is given
    assert mug.state == "stable" and mug.n_obs == 5 and mug.attrs["color"] == "red"
    assert g.edges() == sorted([(MUG, "on", TABLE), (APPLE, "on", TABLE), (APPLE, "next to", MUG)])
    e = g.edge(APPLE, "next to", MUG)
    assert e.confidence == 0.6 and e.source == "llm:qwen3-vl"
    # networkx access: keyed by predicate
    assert g.nx.has_edge(MUG, TABLE, key="on")
    assert g.nx.nodes[MUG]["label"] == "Mug"
    assert g.edges("on") == sorted([(MUG, "on", TABLE), (APPLE, "on", TABLE)])
    # snapshots do not alias the graph
    mug.centroid[0] = 99.0
    assert g.node(MUG).centroid[0] == 1.0


def test_bad_input_is_refused_with_clear_messages():
    g = kitchen()
    with pytest.raises(ValueError, match="unknown predicate 'beside'"):
        g.add_edge(MUG, "beside", TABLE)
    with pytest.raises(KeyError, match="object node 'Sofa|1' is not in the graph"):
        g.add_edge(MUG, "on", "Sofa|1")
    with pytest.raises(ValueError, match="unknown node state 'moved'"):
        g.add_node("Cup|1", "Cup", state="moved")
    with pytest.raises(ValueError, match="already exists"):
        g.add_node(MUG, "Mug")
    with pytest.raises(TypeError, match="must be a str"):
        g.add_node(7, "Mug")
    with pytest.raises(ValueError, match="centroid contains NaN"):
        g.add_node("Cup|1", "Cup", centroid=[0, np.nan, 0])
    with pytest.raises(ValueError, match="confidence must be in"):
        g.add_edge(MUG, "on", TABLE, confidence=1.5)
    with pytest.raises(ValueError, match="self-loop"):
        g.add_edge(MUG, "next to", MUG)
    with pytest.raises(ValueError, match="last_seen 1 is before first_seen 5"):
        g.add_node("Cup|1", "Cup", first_seen=5, last_seen=1)
    with pytest.raises(ValueError, match="unknown field"):
        g.update_node(MUG, colour="blue")
    with pytest.raises(KeyError, match="'Cup|9' is not in the graph"):
        g.node("Cup|9")
    assert "Cup|1" not in g  # nothing half-added


def test_update_remove_and_history():
    g = kitchen()
    g.begin_stage("stage2")
    g.update_node(MUG, state="missing")
    g.add_node("Mug|moved", "Mug", state="appeared", centroid=[3.0, 1.0, 0.9], attrs={"twin": MUG})
    rec = g.remove_node(APPLE, reason="deleted by change detection")
    assert set(rec.edges) == {(APPLE, "on", TABLE), (APPLE, "next to", MUG)}
    assert rec.stage == "stage2" and rec.node.label == "Apple"
    assert g.removed_nodes[0].reason == "deleted by change detection"
    assert g.edges() == [(MUG, "on", TABLE)]
    assert g.stages == ["stage1", "stage2"]
    h = g.history
    assert h["stage1"] == {APPLE: "stable", TABLE: "stable", MUG: "stable"}
    assert h["stage2"] == {TABLE: "stable", MUG: "missing", "Mug|moved": "appeared"}
    assert g.node_history(MUG) == [("stage1", "stable"), ("stage2", "missing")]
    assert g.node_history(APPLE) == [("stage1", "stable")]
    with pytest.raises(ValueError, match="exists already"):
        g.begin_stage("stage1")
    # update with a new box moves the centroid with it; attrs merge
    g.update_node(TABLE, box=AABB([2, 2, 0], [3, 3, 1]), attrs={"k": 1})
    np.testing.assert_allclose(g.node(TABLE).centroid, [2.5, 2.5, 0.5])
    assert g.node(TABLE).attrs == {"k": 1}
    g.remove_edge(MUG, "on", TABLE)
    assert g.edges() == []
    with pytest.raises(KeyError, match="no edge"):
        g.remove_edge(MUG, "on", TABLE)


def test_diff_added_removed_moved_and_edges():
    old = kitchen()
    new = old.copy()
    new.update_node(MUG, centroid=[1.5, 0.0, 0.85], box=None)  # moved 0.5 m
    new.update_node(APPLE, centroid=[1.25, 0.1, 0.84])  # 5 cm: below the threshold
    new.remove_node(TABLE)
    new.add_node("Bowl|1", "Bowl", state="appeared", centroid=[0, 0, 0])
    new.add_edge("Bowl|1", "next to", MUG)
    d = old.diff(new, move_threshold=0.1)
    assert d.added_nodes == ["Bowl|1"] and d.removed_nodes == [TABLE]
    assert list(d.moved_nodes) == [MUG] and d.moved_nodes[MUG] == pytest.approx(0.5)
    assert d.added_edges == [("Bowl|1", "next to", MUG)]
    assert d.removed_edges == sorted([(MUG, "on", TABLE), (APPLE, "on", TABLE)])
    assert d.state_changes == {} and d.changed_edges == []
    assert not d.is_empty and "1 moved" in d.summary()
    newer = old.copy()
    newer.add_edge(MUG, "on", TABLE, confidence=0.4, source="geometric")  # overwrite: same triple
    newer.update_node(MUG, state="missing")
    d2 = old.diff(newer)
    assert d2.changed_edges == [(MUG, "on", TABLE)] and d2.added_edges == [] == d2.removed_edges
    assert d2.state_changes == {MUG: ("stable", "missing")}
    assert old.diff(old.copy()).is_empty
    assert old.diff(new, move_threshold=0.01).moved_nodes.keys() == {MUG, APPLE}
    json.dumps(d.to_dict())


def test_json_round_trip_is_exact(tmp_path):
    g = kitchen()
    g.begin_stage("stage2")
    g.update_node(MUG, state="missing")
    g.remove_node(APPLE, reason="gone")
    p = g.save(tmp_path / "sub" / "scene_graph.json")
    data = json.loads(p.read_text())
    assert data["schema_version"] == SCHEMA_VERSION and data["directed"] and data["multigraph"]
    assert {e["key"] for e in data["edges"]} == {"on"}
    h = SceneGraph.load(p)
    assert h.to_json() == g.to_json()
    assert h.history == g.history and h.stage == "stage2"
    assert h.removed_nodes[0].node.label == "Apple" and h.removed_nodes[0].edges == g.removed_nodes[0].edges
    np.testing.assert_allclose(h.node(TABLE).feature, np.linspace(-1, 1, 8), rtol=1e-6)
    assert h.node(TABLE).box.to_dict() == g.node(TABLE).box.to_dict()
    assert h.edge(MUG, "on", TABLE).confidence == 0.9
    # the file is plain networkx node-link data too
    nxg = nx.node_link_graph(data, edges="edges")
    assert isinstance(nxg, nx.MultiDiGraph) and nxg.has_edge(MUG, TABLE, key="on")
    assert not list(tmp_path.glob("sub/.*tmp"))  # atomic write leaves no temp file


def test_load_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"schema": "dsg-env/scene-graph", "nodes": [')
    with pytest.raises(GraphFormatError, match=r"broken\.json: corrupt JSON"):
        SceneGraph.load(p)
    with pytest.raises(FileNotFoundError, match="nope.json"):
        SceneGraph.load(tmp_path / "nope.json")
    good = kitchen().to_json()
    bad = json.loads(json.dumps(good))
    bad["schema_version"] = SCHEMA_VERSION + 1
    (tmp_path / "newer.json").write_text(json.dumps(bad))
    with pytest.raises(GraphFormatError, match=r"newer\.json: unsupported schema_version"):
        SceneGraph.load(tmp_path / "newer.json")
    bad = json.loads(json.dumps(good))
    bad["edges"][0]["key"] = "hovering"
    (tmp_path / "pred.json").write_text(json.dumps(bad))
    with pytest.raises(GraphFormatError, match=r"pred\.json: edge #0 .*unknown predicate 'hovering'"):
        SceneGraph.load(tmp_path / "pred.json")
    bad = json.loads(json.dumps(good))
    bad["edges"][0]["target"] = "Ghost|1"
    (tmp_path / "dangling.json").write_text(json.dumps(bad))
    with pytest.raises(GraphFormatError, match=r"dangling\.json: edge #0 .*'Ghost\|1' is not in the graph"):
        SceneGraph.load(tmp_path / "dangling.json")
    bad = json.loads(json.dumps(good))
    bad["nodes"][1]["state"] = "teleported"
    (tmp_path / "state.json").write_text(json.dumps(bad))
    with pytest.raises(GraphFormatError, match=r"state\.json: node #1 .*unknown node state"):
        SceneGraph.load(tmp_path / "state.json")
    (tmp_path / "other.json").write_text(json.dumps({"nodes": []}))
    with pytest.raises(GraphFormatError, match="not a scene-graph file"):
        SceneGraph.load(tmp_path / "other.json")


def test_graphml_flattens_vectors(tmp_path):
    g = kitchen()
    p = g.to_graphml(tmp_path / "g.graphml")
    h = nx.read_graphml(p)
    assert h.number_of_nodes() == 3 and h.number_of_edges() == 3
    t = h.nodes[TABLE]
    assert t["label"] == "DiningTable" and t["state"] == "stable"
    assert (t["box_min_x"], t["box_max_z"]) == (0.5, 0.8)
    assert [t[f"feature_{i}"] for i in range(8)] == pytest.approx(np.linspace(-1, 1, 8), rel=1e-6)
    assert "box_min_x" not in h.nodes[APPLE] and h.nodes[APPLE]["centroid_z"] == pytest.approx(0.84)
    assert json.loads(h.nodes[MUG]["attr_tags"]) == ["cup", 2]
    preds = sorted(d["predicate"] for _, _, d in h.edges(data=True))
    assert preds == ["next to", "on", "on"]
    assert {d["source"] for _, _, d in h.edges(data=True)} == {"gt", "llm:qwen3-vl"}


ids = st.text(alphabet="abcXYZ|+.0123", min_size=1, max_size=8)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(ids, st.sampled_from(["stable", "appeared", "missing"]),
                          st.lists(st.floats(-50, 50), min_size=3, max_size=3)), min_size=1, max_size=8,
                unique_by=lambda t: t[0]),
       st.lists(st.tuples(st.integers(0, 7), st.integers(0, 7), st.sampled_from(["on", "in", "next to", "under"]),
                          st.floats(0, 1)), max_size=12))
def test_round_trip_property(nodes, edges):
    g = SceneGraph()
    for nid, state, c in nodes:
        g.add_node(nid, "Thing", state=state, centroid=c, n_obs=3)
    names = [n[0] for n in nodes]
    for i, j, p, c in edges:
        if i < len(names) and j < len(names) and i != j:
            g.add_edge(names[i], p, names[j], confidence=c, source="geometric")
    h = SceneGraph.from_json(json.loads(json.dumps(g.to_json())))
    assert h.to_json() == g.to_json()
    assert g.diff(h).is_empty


def test_gymnasium_conventions_scene_graph_equality():
    # gymnasium's check_env compares info["scene_graph"] of two resets with the same seed with ==.
    a = SceneGraph("g", meta={"score": float("nan")})
    a.add_node("Mug|1", "Mug", centroid=[1, 0, 0.9], feature=np.array([0.5, 1.0], np.float32))
    a.add_node("Table|1", "DiningTable", centroid=[1, 0, 0.4])
    a.add_edge("Mug|1", "on", "Table|1", confidence=0.9, source="geometric")
    b = a.copy()
    assert a == b and a is not b  # a NaN in meta compares equal
    b.add_edge("Table|1", "under", "Mug|1", confidence=0.5, source="geometric")
    assert a != b
    c = a.copy()
    c.meta["x"] = 1
    assert a != c and a != "not a graph"
    with pytest.raises(TypeError):
        hash(a)
