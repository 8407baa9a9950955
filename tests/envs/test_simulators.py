"""The env over either simulator backend: ``EnvConfig.simulator``, the EmbodiedSimulator protocol
as the env and the tasks use it, and the AI2-THOR path against the fake Controller (tests/fake_thor.py:
real ``ai2thor.server.Event`` objects built from the recorded fixture; no Unity build runs here)."""

from __future__ import annotations

import numpy as np
import pytest

from dsg_env.envs import DynamicSceneEnv
from dsg_env.envs.map_cache import Walkthrough, cache_inputs
from dsg_env.geometry import TELEPORTED
from dsg_env.sim.base import EmbodiedSimulator
from dsg_env.sim.builtin.simulator import BuiltinSimulator
from dsg_env.sim.thor import ThorSimulator

THOR = {"simulator": "ai2thor", "scene": "FloorPlan1", "width": 64, "height": 48, "graph_source": "oracle"}
PROTOCOL = set(EmbodiedSimulator.__abstractmethods__) | set(EmbodiedSimulator.__annotations__) | {"close",
                                                                                                "instance_in_view"}


class _Recorder:
    """Forwards to a simulator and records the name of every member read."""

    def __init__(self, sim):
        object.__setattr__(self, "_sim", sim)
        object.__setattr__(self, "used", set())

    def __getattr__(self, name):
        self.used.add(name)
        return getattr(self._sim, name)


def test_simulator_is_validated_and_builtin_by_default():
    env = DynamicSceneEnv(scene="FloorPlan1", width=32, height=32, graph_source="none")
    assert env.config.simulator == "builtin" and isinstance(env.sim, BuiltinSimulator)
    with pytest.raises(ValueError, match=r"simulator must be one of \['builtin', 'ai2thor'\]"):
        DynamicSceneEnv(simulator="unity")


def test_simulator_settings_reach_the_backend_config(fake_thor):
    env = DynamicSceneEnv(scene="FloorPlan1", width=32, height=32, graph_source="none",
                          simulator_settings={"render_cache": 0, "agent_radius": 0.15})
    assert env.sim.config.render_cache == 0 and env.sim.config.agent_radius == 0.15
    env = DynamicSceneEnv(simulator_settings={"controller_kwargs": {"platform": "CloudRendering", "quality": "Low"}},
                          **THOR)
    env.reset(seed=0)
    assert env.sim.controller.params["platform"] == "CloudRendering"  # what the Controller was given
    assert env.sim.controller.params["quality"] == "Low" and env.sim.controller.params["width"] == 64
    assert env.config_dict()["simulator_settings"]["controller_kwargs"]["platform"] == "CloudRendering"
    env.close()
    with pytest.raises(ValueError, match=r"simulator_settings: \['platform'\] not settable fields of ThorConfig"):
        DynamicSceneEnv(simulator="ai2thor", simulator_settings={"platform": "CloudRendering"})
    with pytest.raises(ValueError, match=r"\['width'\] not settable fields of BuiltinConfig"):
        DynamicSceneEnv(simulator_settings={"width": 10})


def test_ai2thor_without_the_package_is_one_line(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ai2thor", None)
    with pytest.raises(ImportError, match=r"pip install 'dsg-env\[thor\]'") as e:
        DynamicSceneEnv(**THOR)
    assert "\n" not in str(e.value)


def test_env_and_tasks_call_only_protocol_members():
    """Every simulator member a reset, steps, a relocation event and rendering read is declared by
    EmbodiedSimulator (a builtin-only call would make the AI2-THOR backend fail)."""
    import tasks  # noqa: F401 - registers the ids
    from tasks.change_query import ChangeQueryEnv
    from tasks.object_search import MovedObjectSearchEnv

    used = set()
    for cls, source in ((DynamicSceneEnv, "oracle"), (MovedObjectSearchEnv, "stale"), (ChangeQueryEnv, "oracle")):
        env = cls(scene="FloorPlan1", width=32, height=32, graph_source=source, events=(2,), render_mode="rgb_array")
        env.sim = rec = _Recorder(env.sim)
        env.reset(seed=0)
        for a in (0, 1, 0, 3):
            env.step(a)
        env.render()
        env.graph_accuracy()
        used |= rec.used
    assert {"teleport", "relocate", "instance_in_view", "agent_xy", "camera_pose", "room_info"} <= used
    assert used <= PROTOCOL, sorted(used - PROTOCOL)


def test_env_runs_on_the_ai2thor_backend(fake_thor):
    env = DynamicSceneEnv(num_moved=2, events=(3,), event_moved=1, **THOR)
    assert isinstance(env.sim, ThorSimulator)
    obs, info = env.reset(seed=0)
    calls = [c for c, _ in env.sim.controller.calls]
    assert "Teleport" in calls and "PlaceObjectAtPoint" in calls  # random start, relocation
    assert env.observation_space.contains(obs) and obs["rgb"].shape == (48, 64, 3)
    assert len(info["moved_ids"]) == 2
    nodes = {n.id: n for n in env.scene_graph.nodes()}
    for oid in info["moved_ids"]:
        assert nodes[oid].state == "appeared"
    np.testing.assert_allclose(obs["pose"][:3], env.sim.camera_pose()[:3, 3], atol=1e-5)
    for a in (1, 0, 2):  # RotateLeft, MoveAhead, RotateRight; the event after the third step
        obs, r, term, trunc, info = env.step(a)
        assert env.observation_space.contains(obs) and not term
    assert len(info["moved_ids"]) == 3 and len(env.relocations) == 3
    moved = info["moved_ids"][-1]
    lagging = env.scene_graph.nodes()
    for a in (3, 4):  # LookUp, LookDown: step 5 updates the graph (graph_every=5)
        obs, r, term, trunc, info = env.step(a)
    now = {o.object_id: o for o in env.sim.objects()}
    nodes = {n.id: n for n in env.scene_graph.nodes()}
    assert not np.allclose(next(n for n in lagging if n.id == moved).box.center, now[moved].aabb.center)
    np.testing.assert_allclose(nodes[moved].box.center, now[moved].aabb.center)  # the oracle followed it
    assert env.graph_accuracy()["f1"] == pytest.approx(1.0)
    obs, r, term, trunc, info = env.step(5)
    assert term
    env.close()
    assert env.sim.controller is None


def test_walkthrough_and_cache_key_on_the_ai2thor_backend(fake_thor):
    env = DynamicSceneEnv(**THOR)
    env.reset(seed=1)
    poses = env.walkthrough_poses()
    w = Walkthrough(env.sim, poses)
    f = w[0]
    np.testing.assert_allclose(f.T_wc, poses[0], atol=1e-9)
    assert f.meta[TELEPORTED] and f.depth.shape == (48, 64)
    inputs = cache_inputs(env.sim, w, {}, relations=False)
    assert inputs["scene"] == "FloorPlan1" and inputs["simulator"]["rotate_step"] == 30.0


def test_object_search_on_the_ai2thor_backend(fake_thor):
    from tasks.object_search import ObjectSearchEnv

    env = ObjectSearchEnv(**THOR)
    obs, info = env.reset(seed=0)
    assert info["goal_category"] in {"Bread", "Knife", "Statue"}  # CreditCard has no goal index
    assert len(env.goal_nodes) > 0 and np.isfinite(info["shortest_path_length"])
    obs, r, term, trunc, info = env.step(0)
    assert env.observation_space.contains(obs) and np.isfinite(info["distance_to_goal"])
