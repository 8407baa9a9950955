"""The facade's cached metadata against a recording of the facade that rebuilt it on every step.

``data/facade_metadata_before.json.gz`` holds the metadata of every event of :func:`run_sequence`,
recorded with the facade that rebuilt every object dict and AABB on every step (``currentTime``,
a clock, and ``errorCode``, which has followed AI2-THOR's error codes since, left out).
"""

from __future__ import annotations

import copy
import gzip
import json
import math
from pathlib import Path

import pytest

from dsg_env.sim.builtin.rooms import SceneObject
from dsg_env.sim.controller import Controller

RECORD = Path(__file__).parent / "data" / "facade_metadata_before.json.gz"


def run_sequence(late: bool = False) -> list[dict]:
    """Metadata of every event of a fixed sequence: moves, collisions, a relocation, object edits, a reset.

    ``late``: read each event's metadata only after the whole sequence ran (where the facade allows).
    """
    c = Controller(scene="FloorPlan401", width=40, height=30, renderDepthImage=True, renderInstanceSegmentation=True)
    events = [c.last_event]

    def step(**kw):
        events.append(c.step(**kw))
        return None if late else events[-1].metadata

    step(action="MoveAhead")
    step(action="RotateLeft")
    step(action="LookDown")
    step(action="InitialRandomSpawn", randomSeed=3, numObjects=4)
    md = events[-1].metadata
    moved = md["actionReturn"][0]
    step(action="Pass")
    for _ in range(4):  # walk into a wall: failed moves (collisions) leave the scene as it was
        step(action="MoveAhead", moveMagnitude=0.5)
    step(action="RotateRight", degrees=30)
    old = next(o for o in events[0].metadata["objects"] if o["objectId"] == moved["objectId"])
    step(action="SetObjectPoses", objectPoses=[{"objectName": old["objectId"], "position": old["position"],
                                                "rotation": old["rotation"]}])
    step(action="DisableObject", objectId=md["actionReturn"][1]["objectId"])
    step(action="CreateObject", objectType="SoapBar", randomSeed=1)
    step(action="LookUp")
    step(action="MoveBack")
    events.append(c.reset(scene="FloorPlan401", seed=2))
    step(action="RotateLeft")
    return [e.metadata for e in events]


def _comparable(md: dict) -> dict:
    return {k: v for k, v in md.items() if k not in ("currentTime", "errorCode")}


def _same(a, b, path: str = "") -> str | None:
    """The first path where ``a`` and ``b`` differ (None: equal). Floats may differ in the last bits: numpy's
    SIMD dot products round by the CPU they run on (the recording's machine and an AMD EPYC differed in the
    17th digit of ``distance``); everything else (keys, types, strings, list order) must be equal."""
    if isinstance(a, float) and isinstance(b, float):
        return None if math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12) else f"{path}: {a!r} != {b!r}"
    if type(a) is not type(b):
        return f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        if sorted(a) != sorted(b):
            return f"{path}: keys {sorted(a)} != {sorted(b)}"
        return next((d for k in a if (d := _same(a[k], b[k], f"{path}/{k}"))), None)
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} items != {len(b)}"
        return next((d for i, (x, y) in enumerate(zip(a, b)) if (d := _same(x, y, f"{path}[{i}]"))), None)
    return None if a == b else f"{path}: {a!r} != {b!r}"


def test_facade_metadata_cached_equals_the_recording():
    """Every event's metadata equals the recorded one, and events share nothing mutable."""
    with gzip.open(RECORD, "rt") as f:
        before = json.load(f)
    for late in (False, True):  # metadata read right after its step, or after the scene changed further
        now = run_sequence(late)
        assert len(now) == len(before)
        for k, (md, ref) in enumerate(zip(now, before)):
            got = json.loads(json.dumps(_comparable(md)))  # tuples -> lists, as recorded
            diff = _same(got, ref)
            assert diff is None, f"event {k} ({ref['lastAction']}, late={late}) differs at {diff}"
    # changing one event's metadata in place leaves the next event (same scene, same pose) alone
    c = Controller(scene="FloorPlan401", width=40, height=30)
    ev = c.step(action="Pass")
    snapshot = _comparable(copy.deepcopy(ev.metadata))
    o = ev.metadata["objects"][0]
    o["position"]["x"] += 1.0
    o["axisAlignedBoundingBox"]["cornerPoints"][0][0] += 1.0
    o["receptacleObjectIds"].append("x")
    ev.metadata["colors"][0]["color"][0] = -1
    ev.metadata["sceneBounds"]["center"]["x"] += 1.0
    assert _comparable(c.step(action="Pass").metadata) == snapshot


def test_facade_metadata_cached_boxes_once_per_pose(monkeypatch):
    """Steps that leave the scene alone compute no object box; moving one object computes only its box."""
    calls = []
    aabb = SceneObject.aabb

    def counted(self):
        calls.append(self.object_id)
        return aabb(self)

    monkeypatch.setattr(SceneObject, "aabb", counted)
    c = Controller(scene="FloorPlan401", width=40, height=30, renderInstanceSegmentation=True)
    calls.clear()
    for action in ("MoveAhead", "RotateLeft", "LookDown", "Pass"):
        md = c.step(action=action).metadata
        assert md["lastActionSuccess"] and len(md["objects"]) > 20
    assert calls == []
    small = next(o for o in md["objects"] if o["pickupable"])
    pos = dict(small["position"], x=small["position"]["x"] + 0.02)
    md = c.step(action="SetObjectPoses", objectPoses=[{"objectId": small["objectId"], "position": pos}]).metadata
    assert md["lastActionSuccess"], md["errorMessage"]
    assert next(o for o in md["objects"] if o["objectId"] == small["objectId"])["position"]["x"] == pytest.approx(pos["x"])
    assert set(calls) == {small["objectId"]}
