"""One NodeState enum (str-valued), one validated state transition on the map, one stage loop."""

import json

import numpy as np
import pytest

from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NODE_STATES, UNCERTAIN, NodeState
from dsg_env.mapping.config import MapConfig
from dsg_env.mapping.objects import MapObject
from dsg_env.mapping.semantic_map import SemanticGaussianMap
from dsg_env.pipeline import DSG, StageRun
from dsg_env.sim.base import scene_kind
from dsg_env.sim.scenes import FLOORPLAN_BASE, ROOM_KINDS, floorplan_kind, floorplan_name


def test_node_state_is_its_text():
    s = NodeState.MISSING
    assert s == "missing" and {"missing": 1}[s] == 1 and f"{s}" == "missing" and str(s) == "missing"
    assert json.dumps({"state": s, s: 0}) == '{"state": "missing", "missing": 0}'
    assert NodeState.parse(" Stable ") is NodeState.STABLE and [str(x) for x in NODE_STATES] == [
        "stable", "appeared", "missing"]
    assert UNCERTAIN not in NODE_STATES
    with pytest.raises(ValueError, match="unknown node state 'gone'"):
        NodeState.parse("gone")


def test_graph_nodes_carry_the_enum_and_write_plain_strings():
    g = SceneGraph()
    g.add_node("a", "Mug", state="missing")
    assert g.node("a").state is NodeState.MISSING
    back = SceneGraph.from_json(json.loads(json.dumps(g.to_json())))
    assert back.node("a").state is NodeState.MISSING
    with pytest.raises(ValueError, match="unknown node state"):
        g.add_node("b", "Mug", state="uncertain")


def _map_with_object() -> SemanticGaussianMap:
    m = SemanticGaussianMap(MapConfig(device="cpu"))
    m.objects_by_id[7] = MapObject(7, np.ones(4, np.float32) / 2)
    return m


def test_set_state_is_validated_and_records_the_reason():
    m = _map_with_object()
    assert m.set_state(7, "missing", "missing (current view)") is True
    assert m.objects_by_id[7].state is NodeState.MISSING
    assert m.set_state(7, NodeState.MISSING, "again") is False  # no change: not recorded
    assert m.set_state(7, NodeState.STABLE, "stable (current view: associated)") is True
    assert [(t["from"], t["to"], t["reason"]) for t in m.transitions] == [
        ("stable", "missing", "missing (current view)"), ("missing", "stable", "stable (current view: associated)")]
    with pytest.raises(ValueError, match="cannot become appeared"):
        m.set_state(7, "appeared", "moved")
    with pytest.raises(ValueError, match="unknown node state"):
        m.set_state(7, "uncertain", "eq. 6")
    with pytest.raises(ValueError, match="needs a reason"):
        m.set_state(7, "missing", " ")
    with pytest.raises(KeyError, match="no object 3"):
        m.set_state(3, "missing", "gone")


def test_run_stage_is_the_one_stage_loop(monkeypatch):
    d = DSG(detector=object())
    calls = []
    monkeypatch.setattr(d, "update", lambda f: calls.append(("update", f)) or type("R", (), {"skipped": None})())
    monkeypatch.setattr(d, "begin_stage", lambda: calls.append(("begin",)))
    monkeypatch.setattr(d, "scene_graph", lambda relations=True: calls.append(("graph", relations)) or "G")
    seen = []
    first = d.run_stage([1, 2], graph=False, on_update=lambda f, rep: seen.append(f))
    assert isinstance(first, StageRun) and first.keyframes == 2 and first.graph is None and seen == [1, 2]
    assert calls == [("update", 1), ("update", 2)]  # the first stage of a fresh map is no revisit
    calls.clear()
    second = d.run_stage([3], relations=False)
    assert calls == [("begin",), ("update", 3), ("graph", False)] and second.graph == "G"


def test_room_kinds_and_floorplans_have_one_table():
    assert ROOM_KINDS == tuple(FLOORPLAN_BASE)
    for kind in ROOM_KINDS:
        for i in (1, 30):
            name = floorplan_name(kind, i)
            assert scene_kind(name) == (kind, FLOORPLAN_BASE[kind] + i) and floorplan_kind(FLOORPLAN_BASE[kind] + i) == kind
    assert floorplan_kind(31) is None and floorplan_kind(200) is None
    with pytest.raises(ValueError, match="1..30"):
        floorplan_name("kitchen", 31)
    with pytest.raises(ValueError, match="unknown room kind"):
        floorplan_name("garage", 1)
