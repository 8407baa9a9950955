"""The AI2-THOR backend against a fake Controller that serves real ``ai2thor.server.Event`` objects
built from the recorded metadata fixture (tests/fake_thor.py); no Unity build runs here."""

from __future__ import annotations

import numpy as np
import pytest

from dsg_env.geometry import look_at, unity_to_world, yaw_pitch_pose
from dsg_env.sim.backends import make_simulator
from dsg_env.sim.base import EmbodiedSimulator
from dsg_env.sim.thor import ThorConfig, ThorSimulator, ThorUnavailableError

pytest.importorskip("ai2thor.server")
from ai2thor.server import Event  # noqa: E402


@pytest.fixture
def sim(fake_thor):
    s = ThorSimulator(ThorConfig(width=64, height=48, rotate_step=30.0))
    s.reset("FloorPlan1")
    yield s
    s.close()


def test_both_backends_implement_the_protocol(sim):
    builtin = make_simulator("builtin", width=32, height=32)
    for s in (builtin, sim):
        assert isinstance(s, EmbodiedSimulator)
    assert isinstance(sim.controller.last_event, Event)  # the real ai2thor class, not a stand-in

    stubs = {name: (lambda self, *a, **k: None) for name in EmbodiedSimulator.__abstractmethods__ - {"relocate"}}
    partial = type("Partial", (EmbodiedSimulator,), stubs)  # a backend without relocate() cannot be built
    with pytest.raises(TypeError, match="relocate"):
        partial()


def test_controller_parameters_and_first_frame(sim, ai2thor_fixture_dir):
    p = sim.controller.params
    assert (p["width"], p["height"], p["rotateStepDegrees"], p["gridSize"]) == (64, 48, 30.0, 0.25)
    assert p["renderDepthImage"] and p["renderInstanceSegmentation"] and p["snapToGrid"] is False
    f = sim.frame()
    assert f.rgb.shape == (48, 64, 3) and f.depth.shape == (48, 64) and f.instance.shape == (48, 64)
    # the fixture's agent: Unity (0, 0.901, -1.25) facing rotation.y 90 (world +x), horizon 0
    np.testing.assert_allclose(sim.agent_xy, [0.0, -1.25])
    assert sim.agent_yaw == pytest.approx(0.0) and sim.horizon == pytest.approx(0.0)
    np.testing.assert_allclose(f.T_wc, yaw_pitch_pose([0.0, -1.25, 1.5759992599487305], 0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(sim.camera_pose(), f.T_wc)
    assert f.K[0, 2] == 32.0 and f.K[1, 2] == 24.0 and f.K[1, 1] == pytest.approx(24.0)  # vertical fov 90


def test_objects_are_converted_to_the_world_frame(sim):
    objs = {o.object_id: o for o in sim.objects()}
    bread = objs["Bread|-00.78|+01.00|+00.21"]
    md = next(o for o in sim.controller.last_event.metadata["objects"] if o["objectType"] == "Bread")
    np.testing.assert_allclose(bread.position, unity_to_world(md["position"]))
    assert bread.aabb.min[2] < bread.position[2] < bread.aabb.max[2]  # z is up
    assert bread.pickupable and bread.parent_receptacles == ["CounterTop|-01.24|+00.97|-00.64"]
    assert objs["Floor|+00.00|+00.00|+00.00"].structural


def test_reachable_positions_lie_on_the_grid(sim):
    r = sim.reachable_positions()
    assert len(r) > 100 and r.shape[1] == 3
    np.testing.assert_array_equal(np.round(r[:, :2] / 0.25) * 0.25, r[:, :2])  # float32 noise snapped
    assert [c for c, _ in sim.controller.calls].count("GetReachablePositions") == 1
    sim.reachable_positions()
    assert [c for c, _ in sim.controller.calls].count("GetReachablePositions") == 1  # cached


def test_navigation_actions(sim):
    r = sim.teleport([-3.0, 2.0], yaw_deg=90.0, horizon=0.0)
    assert r.success and np.allclose(sim.agent_xy, [-3.0, 2.0]) and sim.agent_yaw == pytest.approx(90.0)
    assert sim.step("MoveAhead").success
    np.testing.assert_allclose(sim.agent_xy, [-3.0, 2.25], atol=1e-9)  # world +y
    assert sim.step("RotateLeft").success and sim.agent_yaw == pytest.approx(120.0)
    assert sim.step("LookDown").success and sim.horizon == pytest.approx(30.0)
    assert not sim.step("LookDown", degrees=60).success and sim.horizon == pytest.approx(30.0)
    assert not sim.teleport([-1.0, -0.6]).success  # on the counter
    r = sim.step("NoSuchAction")  # Controller.step raises ValueError; the backend reports it
    assert not r.success and r.error_code == "InvalidAction"


def test_render_pose_uses_a_third_party_camera_and_keeps_the_agent(sim):
    before = (sim.agent_xy.copy(), sim.agent_yaw, sim.horizon)
    bread = next(o for o in sim.objects() if o.object_type == "Bread")
    eye = bread.aabb.center + np.array([1.0, 0.0, 0.3])
    T = yaw_pitch_pose(eye, 180.0, 15.0)
    f = sim.render_pose(T)
    assert [c for c, _ in sim.controller.calls][-1] == "AddThirdPartyCamera"
    np.testing.assert_allclose(f.T_wc, T, atol=1e-9)
    assert np.any(f.instance == bread.instance_id) and np.all(f.depth[f.instance == bread.instance_id] > 0)
    sim.render_pose(yaw_pitch_pose(eye, 0.0, 0.0), want_rgb=False)
    assert [c for c, _ in sim.controller.calls][-1] == "UpdateThirdPartyCamera"
    assert np.allclose(sim.agent_xy, before[0]) and (sim.agent_yaw, sim.horizon) == before[1:]
    with pytest.raises(ValueError, match="yaw-pitch"):  # an AI2-THOR camera cannot roll
        sim.render_pose(look_at(eye, bread.aabb.center, up=(0.0, 1.0, 1.0)))


def test_relocate_moves_objects_to_other_receptacles(sim):
    v0 = sim.scene_version
    before = {o.object_id: o for o in sim.objects()}
    moves = sim.relocate(2, seed=3)
    assert len(moves) == 2 and sim.scene_version > v0
    now = {o.object_id: o for o in sim.objects()}
    for m in moves:
        assert before[m.object_id].pickupable
        assert m.to_receptacle != m.from_receptacle
        assert now[m.object_id].parent_receptacles == [m.to_receptacle]
        assert not np.allclose(now[m.object_id].position, before[m.object_id].position)
    assert any(c == "PlaceObjectAtPoint" for c, _ in sim.controller.calls)


def test_set_object_poses_keeps_the_objects_it_does_not_list(sim):
    ids = {o.object_id for o in sim.objects()}
    card = next(o for o in sim.objects() if o.object_type == "CreditCard")
    target = card.position + np.array([0.0, 0.3, 0.0])
    r = sim.set_object_poses([{"objectId": card.object_id, "position": target}])
    assert r.success
    assert {o.object_id for o in sim.objects()} == ids  # AI2-THOR drops unlisted movables: all were listed
    moved = next(o for o in sim.objects() if o.object_id == card.object_id)
    np.testing.assert_allclose(moved.position[:2], target[:2], atol=1e-6)


def test_seeded_reset_respawns(fake_thor):
    s = ThorSimulator(ThorConfig(width=32, height=32))
    s.reset("FloorPlan1", seed=1)
    a = {o.object_id: o.position for o in s.objects()}
    assert s.seed == 1 and s.controller.calls[-1][0] == "InitialRandomSpawn"
    s.reset("FloorPlan1")
    b = {o.object_id: o.position for o in s.objects()}
    assert any(not np.allclose(a[k], b[k]) for k in a)


def test_missing_package_is_one_clear_line(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ai2thor", None)
    with pytest.raises(ImportError, match=r"needs the 'ai2thor' package \(pip install"):
        make_simulator("ai2thor")
    with pytest.raises(ValueError, match="unknown simulator"):
        make_simulator("unity")


def test_no_build_offline_is_one_clear_line(tmp_path, monkeypatch):
    pytest.importorskip("ai2thor.controller")
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.ai2thor/releases
    monkeypatch.setenv("DSG_THOR_DOWNLOAD_HOST", "127.0.0.1:9")  # nothing listens there
    with pytest.raises(ThorUnavailableError, match="unreachable") as e:
        ThorSimulator(ThorConfig(width=32, height=32)).reset("FloorPlan1")
    assert "\n" not in str(e.value)
