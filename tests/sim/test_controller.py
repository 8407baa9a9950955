import ast
import importlib.util
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsg_env.geometry import unity_to_world
from dsg_env.sim.controller import RAISING_ERROR_CODES, Controller, Event

ID_RE = re.compile(r"^[A-Za-z]+\|[+-]\d\d\.\d\d\|[+-]\d\d\.\d\d\|[+-]\d\d\.\d\d$")


@pytest.fixture(scope="module")
def fixture_md(ai2thor_fixture_dir):
    return json.loads((ai2thor_fixture_dir / "event_metadata_kitchen.json").read_text())


@pytest.fixture(scope="module")
def controller():
    return Controller(scene="FloorPlan1", width=64, height=48, fieldOfView=90, renderDepthImage=True,
                      renderInstanceSegmentation=True, gridSize=0.25, rotateStepDegrees=90)


def _check_types(ours, ref, path):
    """Every key of ``ref`` is in ``ours`` with the same type (None in ``ref`` allows anything)."""
    if ref is None:
        return
    if isinstance(ref, bool):
        assert isinstance(ours, bool), path
    elif isinstance(ref, (int, float)):
        assert isinstance(ours, (int, float)) and not isinstance(ours, bool), (path, ours)
        if isinstance(ref, float):
            assert isinstance(ours, float), (path, type(ours))
    else:
        assert isinstance(ours, type(ref)), (path, type(ours), type(ref))
    if isinstance(ref, dict):
        missing = set(ref) - set(ours)
        assert not missing, (path, sorted(missing))
        for k in ref:
            _check_types(ours[k], ref[k], f"{path}.{k}")
    elif isinstance(ref, list) and ref and ours:
        _check_types(ours[0], ref[0], f"{path}[0]")


def test_every_fixture_key_and_type(controller, fixture_md):
    md = controller.reset(scene="FloorPlan1").metadata
    assert set(fixture_md) <= set(md)
    top = {k: v for k, v in fixture_md.items() if k != "objects"}
    _check_types({k: md[k] for k in top}, top, "metadata")
    # every object entry has every key of every fixture object, with the same type where the
    # fixture's objects agree on one (None or a value type)
    ref_types: dict[str, set] = {}
    for o in fixture_md["objects"]:
        for k, v in o.items():
            ref_types.setdefault(k, set()).add(type(v))
    assert md["objects"]
    by_type = {}
    for o in md["objects"]:
        assert set(ref_types) <= set(o), sorted(set(ref_types) - set(o))
        for k, types in ref_types.items():
            assert type(o[k]) in types | ({int} if float in types else set()), (o["objectType"], k, type(o[k]))
        by_type.setdefault(o["pickupable"], o)
    # pickupable and furniture entries both match a fixture entry of their kind field by field
    ref_pick = next(o for o in fixture_md["objects"] if o["pickupable"])
    ref_furn = next(o for o in fixture_md["objects"] if o["objectType"] == "CounterTop")
    _check_types(by_type[True], ref_pick, "pickupable")
    _check_types(by_type[False], ref_furn, "furniture")


def test_metadata_is_in_unity_coordinates(controller):
    ev = controller.reset(scene="FloorPlan1")
    md = ev.metadata
    sim = controller.simulator
    ag = md["agent"]
    np.testing.assert_allclose(unity_to_world(ag["position"]), sim.agent_position())
    assert md["cameraPosition"]["y"] == pytest.approx(ag["position"]["y"] + 0.675)
    assert ag["position"]["y"] == pytest.approx(0.9)
    assert md["fov"] == 90.0 and md["screenWidth"] == 64 and md["screenHeight"] == 48
    assert md["lastAction"] == "Initialize" and md["lastActionSuccess"] and md["errorMessage"] == ""
    gt = {o.object_id: o for o in sim.objects()}
    for o in md["objects"]:
        assert ID_RE.match(o["objectId"])
        w = gt[o["objectId"]]
        np.testing.assert_allclose(unity_to_world(o["position"]), w.position)
        c = np.array(o["axisAlignedBoundingBox"]["cornerPoints"])
        np.testing.assert_allclose(unity_to_world(c).min(0), w.aabb.min)
        np.testing.assert_allclose(unity_to_world(c).max(0), w.aabb.max)
        assert o["rotation"]["y"] == pytest.approx((90.0 - w.yaw_deg) % 360.0)
        if o["pickupable"]:
            assert o["parentReceptacles"] and all(p in gt for p in o["parentReceptacles"])
    # a move along the heading changes the Unity position along the facing direction
    yaw_u = np.deg2rad(ag["rotation"]["y"])
    for _ in range(4):
        ev2 = controller.step(action="MoveAhead")
        if ev2.metadata["lastActionSuccess"]:
            p0, p1 = ag["position"], ev2.metadata["agent"]["position"]
            d = np.array([p1["x"] - p0["x"], p1["z"] - p0["z"]])
            np.testing.assert_allclose(d, 0.25 * np.array([np.sin(yaw_u), np.cos(yaw_u)]), atol=1e-9)
            break
        controller.step(action="RotateLeft")
        ag = controller.last_event.metadata["agent"]
        yaw_u = np.deg2rad(ag["rotation"]["y"])


def test_event_images_masks_and_detections(controller):
    ev = controller.step(action="LookDown")
    assert isinstance(ev, Event)
    assert ev.frame.shape == (48, 64, 3) and ev.frame.dtype == np.uint8
    assert ev.depth_frame.shape == (48, 64) and ev.depth_frame.dtype == np.float32
    seg = ev.instance_segmentation_frame
    assert seg.shape == (48, 64, 3) and seg.dtype == np.uint8
    assert ev.instance_masks
    for oid, mask in ev.instance_masks.items():
        assert mask.dtype == bool and mask.any()
        assert np.all(seg[mask] == ev.object_id_to_color[oid])
        x1, y1, x2, y2 = ev.instance_detections2D[oid]
        rows, cols = np.nonzero(mask)
        assert (x1, y1, x2, y2) == (cols.min(), rows.min(), cols.max(), rows.max())
    assert ev.color_to_object_id[ev.object_id_to_color[next(iter(ev.instance_masks))]] in ev.instance_masks
    assert ev.cv2img.shape == ev.frame.shape and np.array_equal(ev.cv2img[..., 0], ev.frame[..., 2])


def test_failed_actions_and_dict_form(controller):
    with pytest.raises(ValueError, match="Invalid action"):
        controller.step(action="Jump")
    ev = controller.last_event
    assert not ev.metadata["lastActionSuccess"] and "Invalid action" in ev.metadata["errorMessage"]
    ev = controller.step(dict(action="RotateLeft", degrees=30))
    assert ev.metadata["lastActionSuccess"] and ev.metadata["lastAction"] == "RotateLeft"
    ev = controller.step("GetReachablePositions")
    pts = ev.metadata["actionReturn"]
    assert isinstance(pts, list) and pts and set(pts[0]) == {"x", "y", "z"}
    with pytest.raises(ValueError, match="needs an action"):
        controller.step()


def test_relocation_actions_through_the_facade():
    c = Controller(scene="FloorPlan401", width=48, height=48)
    md0 = c.last_event.metadata
    ev = c.step(action="InitialRandomSpawn", randomSeed=3, numObjects=4)
    assert ev.metadata["lastActionSuccess"]
    moves = ev.metadata["actionReturn"]
    assert 1 <= len(moves) <= 4
    after = {o["objectId"]: o for o in ev.metadata["objects"]}
    before = {o["objectId"]: o for o in md0["objects"]}
    for m in moves:
        assert after[m["objectId"]]["parentReceptacles"] == [m["toReceptacle"]]
        assert before[m["objectId"]]["parentReceptacles"] == [m["fromReceptacle"]]
        assert after[m["objectId"]]["position"] != before[m["objectId"]]["position"]
    # SetObjectPoses: put an object back where it was (Unity coordinates)
    m = moves[0]
    old = before[m["objectId"]]
    ev = c.step(action="SetObjectPoses", objectPoses=[{"objectName": m["objectId"], "position": old["position"],
                                                       "rotation": old["rotation"]}])
    assert ev.metadata["lastActionSuccess"], ev.metadata["errorMessage"]
    now = {o["objectId"]: o for o in ev.metadata["objects"]}[m["objectId"]]
    for k in "xyz":
        assert now["position"][k] == pytest.approx(old["position"][k], abs=1e-6)
    assert now["parentReceptacles"] == old["parentReceptacles"]
    # DisableObject removes it from metadata
    ev = c.step(action="DisableObject", objectId=m["objectId"])
    assert ev.metadata["lastActionSuccess"]
    assert m["objectId"] not in {o["objectId"] for o in ev.metadata["objects"]}
    ev = c.step(action="DisableObject", objectId=m["objectId"])
    assert not ev.metadata["lastActionSuccess"] and "invalid" in ev.metadata["errorMessage"]


@pytest.mark.parametrize("kw, err, msg", [
    (dict(width=0), ValueError, "positive"), (dict(height=-1), ValueError, "positive"),
    (dict(fieldOfView=0), ValueError, r"\(0, 180\)"), (dict(fieldOfView=180), ValueError, r"\(0, 180\)"),
    (dict(scene="FloorPlan999"), ValueError, "unknown scene"), (dict(fancyOption=1), TypeError, "unknown parameters"),
])
def test_bad_constructor_arguments(kw, err, msg):
    with pytest.raises(err, match=msg):
        Controller(**{"width": 32, "height": 32, **kw})


def test_one_bad_call_does_not_corrupt_the_simulator_facade():
    """A NaN pose fails without touching the scene; a failed reset keeps the loaded scene and its parameters."""
    c = Controller(scene="FloorPlan401", width=32, height=24, renderInstanceSegmentation=True)
    sim = c.simulator
    small = next(o for o in c.last_event.metadata["objects"] if o["pickupable"])
    ev = c.step(action="SetObjectPoses", objectPoses=[{"objectId": small["objectId"],
                                                       "position": {"x": float("nan"), "y": 1.0, "z": 1.0}}])
    assert not ev.metadata["lastActionSuccess"] and "finite" in ev.metadata["errorMessage"]
    assert c.step(action="Pass").metadata["lastActionSuccess"]
    assert ev.get_object(small["objectId"])["position"] == small["position"]
    for kw in (dict(scene="FloorPlan9999"), dict(scene="FloorPlan1", width=0), dict(scene="FloorPlan1", seed="x")):
        with pytest.raises(ValueError):
            c.reset(**kw)
        assert c.simulator is sim and c.scene_name == "FloorPlan401"
        ev = c.step(action="MoveAhead")
        assert ev.frame.shape == (24, 32, 3) and ev.metadata["sceneName"] == "FloorPlan401"


def _ai2thor_raising_codes() -> set[str] | None:
    """The errorCodes for which the installed ai2thor's ``Controller.step`` raises ValueError (read off its source)."""
    spec = importlib.util.find_spec("ai2thor")
    if spec is None or not spec.submodule_search_locations:
        return None
    src = Path(next(iter(spec.submodule_search_locations))) / "controller.py"
    with warnings.catch_warnings():  # its source has invalid escape sequences in docstrings
        warnings.simplefilter("ignore", SyntaxWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        tree = ast.parse(src.read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Controller")
    step = next(n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "step")
    for node in ast.walk(step):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare) and isinstance(node.test.ops[0], ast.In) \
                and "errorCode" in ast.unparse(node.test.left) \
                and any(isinstance(n, ast.Raise) and "ValueError" in ast.unparse(n) for n in node.body):
            return {e.value for e in node.test.comparators[0].elts}
    raise AssertionError(f"no errorCode -> ValueError rule found in {src}")


def test_ai2thor_contract_raising_codes_match_the_installed_ai2thor():
    codes = _ai2thor_raising_codes()
    if codes is None:
        pytest.skip("ai2thor is not installed")
    assert codes == set(RAISING_ERROR_CODES)


_BAD_ID = "Apple|+09.99|+09.99|+09.99"


@pytest.mark.parametrize("action, kw, code", [
    ("Jump", {}, "InvalidAction"),
    (5, {}, "InvalidAction"),
    ("TeleportFull", {"position": {"x": 1.0, "y": 0.9, "z": 1.0}}, "MissingArguments"),
    ("DisableObject", {}, "MissingArguments"),
    ("RelocateObject", {}, "MissingArguments"),
    ("CreateObject", {}, "MissingArguments"),
    ("SetObjectPoses", {}, "MissingArguments"),
    ("RotateLeft", {"degrees": "a lot"}, "InvalidArgument"),
    ("MoveAhead", {"moveMagnitude": "far"}, "InvalidArgument"),
    ("Teleport", {"position": "here"}, "InvalidArgument"),
    ("Teleport", {"position": {"x": 1.0, "y": 0.9}}, "InvalidArgument"),
    ("SetObjectPoses", {"objectPoses": "nope"}, "InvalidArgument"),
    ("DisableObject", {"objectId": 5}, "InvalidArgument"),
    ("InitialRandomSpawn", {"randomSeed": "abc"}, "InvalidArgument"),
    ("CreateObject", {"objectType": "Mug", "randomSeed": 1.5}, "InvalidArgument"),
    # actions that ran and failed: errorCode None (AI2-THOR's Undefined), ValueError never
    ("MoveAhead", {"moveMagnitude": 100.0}, None),
    ("Teleport", {"position": {"x": -5.0, "y": 0.9, "z": 1.0}}, None),
    ("Teleport", {"position": {"x": float("nan"), "y": 0.9, "z": 1.0}}, None),
    ("DisableObject", {"objectId": _BAD_ID}, None),
    ("CreateObject", {"objectType": "Spaceship"}, None),
    ("LookUp", {"degrees": 90}, "LookUpCantExceedMax"),
    ("LookDown", {"degrees": 90}, "LookDownCantExceedMin"),
])
def test_ai2thor_contract_error_codes_and_raising(action, kw, code):
    """Each failure gets AI2-THOR's errorCode and raises as ai2thor's Controller.step would:
    ValueError for the codes of RAISING_ERROR_CODES, RuntimeError for any other failure only
    with raise_for_failure=True; ``lenient=True`` reports without the ValueError."""
    c = Controller(scene="FloorPlan401", width=24, height=16)
    lenient = Controller(scene="FloorPlan401", width=24, height=16, lenient=True)
    raises = code in RAISING_ERROR_CODES
    if raises:
        with pytest.raises(ValueError) as e:
            c.step(action=action, **kw)
        md = c.last_event.metadata
        assert str(e.value) == md["errorMessage"]
    else:
        md = c.step(action=action, **kw).metadata
        with pytest.raises(RuntimeError) as e:
            c.step(action=action, raise_for_failure=True, **kw)
        assert str(e.value) == c.last_event.metadata["errorMessage"]
    assert not md["lastActionSuccess"] and md["errorCode"] == code and md["errorMessage"]
    assert md["lastAction"] == str(action)
    ev = lenient.step(action=action, **kw)
    assert not ev.metadata["lastActionSuccess"] and ev.metadata["errorCode"] == code
    with pytest.raises(RuntimeError):
        lenient.step(action=action, raise_for_failure=True, **kw)
    # the controller keeps working; a success never raises and has errorCode None
    ok = c.step(action="Pass", raise_for_failure=True).metadata
    assert ok["lastActionSuccess"] and ok["errorCode"] is None and ok["errorMessage"] == ""
