import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dsg_env.geometry import Frame, backproject
from dsg_env.sim.base import EmbodiedSimulator, scene_kind
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator


def test_is_a_simulator_and_frames_validate(kitchen_sim):
    assert isinstance(kitchen_sim, EmbodiedSimulator)
    f = kitchen_sim.frame()
    assert isinstance(f, Frame)
    f.validate()
    assert f.rgb.shape == (96, 96, 3) and f.depth.dtype == np.float32 and f.instance.dtype == np.int32
    assert set(np.unique(f.instance)) - {0} <= set(f.instance_ids)
    # camera 0.675 m above the agent base (AI2-THOR)
    assert f.T_wc[2, 3] == pytest.approx(kitchen_sim.agent_position()[2] + 0.675)


def test_scene_names_map_to_room_kinds():
    assert scene_kind("FloorPlan1") == ("kitchen", 1)
    assert scene_kind("FloorPlan30")[0] == "kitchen"
    assert scene_kind("FloorPlan201")[0] == "living_room"
    assert scene_kind("FloorPlan315_physics")[0] == "bedroom"
    assert scene_kind("FloorPlan430")[0] == "bathroom"
    for bad in ("FloorPlan31", "FloorPlan200", "Kitchen", "FloorPlan431", ""):
        with pytest.raises(ValueError, match="unknown scene"):
            scene_kind(bad)


def test_same_seed_same_bytes(fresh_sim):
    a, b = fresh_sim("FloorPlan305"), fresh_sim("FloorPlan305")
    for act in ["MoveAhead", "RotateLeft", "LookDown", "MoveAhead"]:
        fa, fb = a.step(act).frame, b.step(act).frame
        assert fa.rgb.tobytes() == fb.rgb.tobytes() and fa.depth.tobytes() == fb.depth.tobytes()
    c = BuiltinSimulator(BuiltinConfig(width=80, height=80), scene="FloorPlan305", seed=4)
    assert [o.object_id for o in c.objects()] != [o.object_id for o in a.objects()]


def test_navigation_grid_moves_rotations_and_horizon(fresh_sim):
    sim = fresh_sim("FloorPlan1")
    reach = sim.reachable_positions()
    assert reach.shape[1] == 3 and len(reach) > 20
    np.testing.assert_allclose(reach[:, :2] % 0.25, 0.0, atol=1e-9)
    assert np.all(sim.clearance(reach[:, :2]) >= sim.config.agent_radius)
    # find a reachable position with a reachable neighbour along +x and move there
    key = {tuple(np.round(p[:2], 3)) for p in reach}
    p = next(p for p in reach if (round(p[0] + 0.25, 3), round(p[1], 3)) in key)
    assert sim.step("Teleport", position=p, yaw_deg=0.0, horizon=0.0).success
    r = sim.step("MoveAhead")
    assert r.success and r.error_message == ""
    np.testing.assert_allclose(sim.agent_position()[:2], p[:2] + [0.25, 0.0], atol=1e-9)
    assert sim.step("RotateLeft").success and sim.agent_yaw == pytest.approx(90.0)
    assert sim.step("RotateRight", degrees=30).success and sim.agent_yaw == pytest.approx(60.0)
    assert sim.step("LookDown").success and sim.horizon == 30.0
    assert sim.step("LookDown").success and sim.horizon == 60.0
    r = sim.step("LookDown")
    assert not r.success and "horizon" in r.error_message and sim.horizon == 60.0
    assert sim.step("LookUp", degrees=90).success and sim.horizon == -30.0


def test_collision_fails_and_agent_stays(fresh_sim):
    sim = fresh_sim("FloorPlan1")
    sim.step("Teleport", position=sim.reachable_positions()[0], yaw_deg=0.0)
    for _ in range(40):
        before = sim.agent_position().copy()
        r = sim.step("MoveAhead")
        if not r.success:
            break
    assert not r.success and r.error_message.startswith("Collided with: ")
    blocker = r.error_message.split(": ", 1)[1]
    assert blocker in {o.object_id for o in sim.objects()}
    np.testing.assert_array_equal(sim.agent_position(), before)


def test_rotate_step_is_configurable(fresh_sim):
    sim = fresh_sim("FloorPlan1", rotate_step=30.0)
    y0 = sim.agent_yaw
    sim.step("RotateRight")
    assert sim.agent_yaw == pytest.approx((y0 - 30.0) % 360)


@pytest.mark.parametrize("action, kw, msg", [
    ("Fly", {}, "Invalid action"),
    ("Teleport", {"position": {"x": -0.05, "y": 0.9, "z": 1.0}}, "Teleport failed"),
    ("Teleport", {"position": {"x": 1.0, "y": 0.9}}, "keys x, y, z"),
    ("Teleport", {"position": "here"}, "position"),
    ("Teleport", {"position": [1.0, np.nan, 0.9]}, "finite"),
    ("DisableObject", {"objectId": "Apple|+09.99|+09.99|+09.99"}, "appears to be invalid"),
    ("RelocateObject", {"objectId": 5}, "must be a string"),
    ("MoveAhead", {"moveMagnitude": -1}, "positive"),
    ("RotateLeft", {"degrees": "a lot"}, "number"),
    ("TeleportFull", {"position": {"x": 1.0, "y": 0.9, "z": 1.0}}, "missing the following arguments"),
    ("SetObjectPoses", {"objectPoses": "nope"}, "list"),
    ("CreateObject", {"objectType": "Spaceship"}, "cannot add"),
])
def test_bad_input_fails_with_a_message(fresh_sim, action, kw, msg):
    sim = fresh_sim("FloorPlan1")
    pos = sim.agent_position().copy()
    r = sim.step(action, **kw)
    assert not r.success and msg in r.error_message
    np.testing.assert_array_equal(sim.agent_position(), pos)


def _layout(sim):
    return {o.object_id: (o.pos.copy(), o.yaw, o.parent) for o in sim.scene.objects}


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("pose, msg", [
    ({"position": {"x": NAN, "y": 1.0, "z": 1.0}}, "finite"),
    ({"position": {"x": 1.0, "y": INF, "z": 1.0}}, "finite"),
    ({"position": [1.0, -INF, 1.0]}, "finite"),
    ({"position": {"x": "left", "y": 1.0, "z": 1.0}}, "numbers"),
    ({"position": [1000.0, 1000.0, 1.0]}, "outside the room"),
    ({"position": [2.0, 2.0, -1000.0]}, "outside the room"),
    ({"position": [2.0, 2.0, 1.0], "yaw_deg": NAN}, "finite"),
    ({"position": [2.0, 2.0, 1.0], "yaw_deg": "north"}, "number"),
    ({"position": [2.0, 2.0, 1.0], "rotation": {"y": INF}}, "finite"),
])
def test_one_bad_call_does_not_corrupt_the_simulator(fresh_sim, pose, msg):
    """A bad pose fails before anything moves (all poses of the call are checked first), and the
    simulator keeps working; a failed reset keeps the loaded scene."""
    sim = fresh_sim("FloorPlan1", width=32, height=24)
    small = [o for o in sim.scene.objects if o.category == "small"]
    before, version = _layout(sim), sim.scene.version
    good = {"objectId": small[0].object_id, "position": (small[0].center() + [0.0, 0.0, 0.05]).tolist()}
    r = sim.step("SetObjectPoses", objectPoses=[good, {"objectId": small[1].object_id, **pose}])
    assert not r.success and msg in r.error_message, r.error_message
    after = _layout(sim)
    assert sim.scene.version == version and after.keys() == before.keys()
    for oid, (pos, yaw, parent) in before.items():
        np.testing.assert_array_equal(after[oid][0], pos)
        assert after[oid][1:] == (yaw, parent)
    assert all(np.all(np.isfinite(o.aabb.min)) for o in sim.objects())
    assert sim.step("Pass").success and sim.step("RotateLeft").success
    agent = sim.agent_position().copy()
    r = sim.step("Teleport", position={"x": 1.0, "y": 0.9, "z": NAN})
    assert not r.success
    np.testing.assert_array_equal(sim.agent_position(), agent)
    with pytest.raises(ValueError, match="unknown scene"):
        sim.reset("FloorPlan9999")
    assert sim.scene_name == "FloorPlan1" and sim.step("MoveAhead").frame is sim.frame()


def test_teleport_into_furniture_fails(fresh_sim):
    sim = fresh_sim("FloorPlan1")
    fridge = next(o for o in sim.objects() if o.object_type == "Fridge")
    r = sim.step("Teleport", position=fridge.position[:2])
    assert not r.success and "collide" in r.error_message


def test_bad_config():
    for kw, msg in [(dict(width=0), "positive"), (dict(fov=200), r"\(0, 180\)"), (dict(grid_size=0), "gridSize")]:
        with pytest.raises(ValueError, match=msg):
            BuiltinSimulator(BuiltinConfig(**kw))


def test_ground_truth_objects_points_and_room_info(kitchen_sim):
    objs = kitchen_sim.objects()
    ids = {o.object_id for o in objs}
    for o in objs:
        assert o.aabb.contains(o.position, tol=1e-6) or o.structural
        for p in o.parent_receptacles:
            assert p in ids
        for c in o.receptacle_object_ids:
            assert c in ids
    apple = next(o for o in objs if o.pickupable)
    pts = kitchen_sim.object_points(apple.object_id, 300, seed=1)
    assert pts.shape == (300, 3) and np.all(apple.aabb.contains(pts, tol=1e-6))
    np.testing.assert_array_equal(pts, kitchen_sim.object_points(apple.object_id, 300, seed=1))
    with pytest.raises(ValueError, match="positive"):
        kitchen_sim.object_points(apple.object_id, 0)
    with pytest.raises(KeyError, match="invalid"):
        kitchen_sim.object_points("Nope|+00.00|+00.00|+00.00")
    info = kitchen_sim.room_info()
    assert info.kind == "kitchen" and info.receptacles and info.occupancy.dtype == bool
    sc = kitchen_sim.scene
    assert info.occupancy.shape == (int(np.ceil(sc.depth / 0.05)), int(np.ceil(sc.width / 0.05)))
    assert 0.05 < info.occupancy.mean() < 0.8
    # structural surfaces have their own ids and types
    types = {o.object_type for o in objs if o.structural}
    assert types == {"Floor", "Wall", "Ceiling"}


def test_visible_flag_follows_the_image(kitchen_sim):
    f = kitchen_sim.frame()
    seen = set(np.unique(f.instance)) - {0}
    for o in kitchen_sim.objects():
        if o.visible:
            assert o.instance_id in seen


ACTIONS = ["MoveAhead", "MoveBack", "MoveLeft", "MoveRight", "RotateLeft", "RotateRight", "LookUp", "LookDown"]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(ACTIONS + ["Teleport"]), st.floats(-0.5, 7.0), st.floats(-0.5, 7.0)),
                min_size=1, max_size=25),
       st.sampled_from(["FloorPlan2", "FloorPlan203", "FloorPlan302", "FloorPlan402"]))
def test_random_action_sequences_keep_agent_free_and_frames_finite(seq, scene):
    sim = _cached(scene)
    for action, x, y in seq:
        if action == "Teleport":
            r = sim.step("Teleport", position=[x, y], yaw_deg=x * 50)
        else:
            r = sim.step(action)
        assert isinstance(r.success, bool) and (r.success or r.error_message)
        xy = sim.agent_position()[:2]
        assert sim.clearance(xy) >= sim.config.agent_radius - 1e-9  # never inside geometry
        assert 0 < xy[0] < sim.scene.width and 0 < xy[1] < sim.scene.depth
        f = r.frame
        assert np.all(np.isfinite(f.depth)) and f.rgb.dtype == np.uint8
        hit = f.instance > 0
        assert np.all(f.depth[hit] > 0) and np.all(f.depth[~hit] == 0)
        pts = backproject(f.depth, f.K, f.T_wc)
        b = sim.scene.bounds()
        assert np.all(b.contains(pts, tol=1e-3))


_SIMS = {}


def _cached(scene):
    if scene not in _SIMS:
        _SIMS[scene] = BuiltinSimulator(BuiltinConfig(width=48, height=48), scene=scene)
    return _SIMS[scene]


def test_unbounded_work_huge_move_magnitude(fresh_sim):
    """``moveMagnitude=1e12`` collides with a wall without sampling 5e13 path points."""
    import tracemalloc

    sim = fresh_sim("FloorPlan1", width=32, height=24)
    pos = sim.agent_position().copy()
    tracemalloc.start()
    try:
        for a in ("MoveAhead", "MoveBack", "MoveLeft", "MoveRight"):
            r = sim.step(a, moveMagnitude=1e12)
            assert not r.success and r.error_message.startswith("Collided with"), r.error_message
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6, peak
    np.testing.assert_array_equal(sim.agent_position(), pos)
    r = sim.step("MoveAhead", moveMagnitude="far")
    assert not r.success and "number" in r.error_message
