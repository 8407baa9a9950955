"""Every registered DSG id (API checkers, seeding, truncation) and the task rules."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tasks
from dsg_env.envs import ACTIONS
from tasks.change_query import answer_scores, graph_answer
from tasks.object_search import spl

STOP = ACTIONS.index("Stop")
CHEAP = {"graph_source": "oracle", "width": 48, "height": 48}


def test_registry_lists_every_task_and_kind():
    assert len(tasks.ENV_IDS) == 15
    for task in ("ObjectSearch", "MovedObjectSearch", "ChangeQuery"):
        assert f"DSG/{task}-v0" in gym.registry
        assert f"DSG/{task}-Bathroom-v0" in gym.registry
    assert tasks.register_envs() == tasks.ENV_IDS  # idempotent


@pytest.mark.parametrize("env_id", tasks.ENV_IDS)
def test_gymnasium_check_env(env_id):
    # info_graph=False: SceneGraph has no __eq__, so check_env's "same info for the same seed" would
    # compare graph objects by identity; the graph content is checked for determinism below.
    env = gym.make(env_id, render_mode="rgb_array", info_graph=False, **CHEAP)
    check_env(env.unwrapped)
    env.close()


def test_sb3_check_env_warns_only_about_2d_graph_arrays():
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sb3_check(env.unwrapped, warn=True)
    msgs = " ".join(str(w.message) for w in rec)
    assert "unconventional shape" in msgs  # node_feats / edge_index are 2-D (documented)


@pytest.mark.parametrize("env_id", ["DSG/ObjectSearch-v0", "DSG/MovedObjectSearch-v0", "DSG/ChangeQuery-v0"])
def test_same_seed_same_episode(env_id):
    def run(seed):
        env = gym.make(env_id, **CHEAP)
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        traj, graphs = [], [info["scene_graph"].to_json()]
        for _ in range(15):
            obs, r, term, trunc, info = env.step(int(rng.integers(5)))
            traj.append((r, term, trunc, obs["goal"], obs["pose"].tobytes(), obs["rgb"].tobytes()))
        graphs.append(info["scene_graph"].to_json())
        return info["scene"], info["moved_ids"], traj, graphs

    assert run(7) == run(7)
    assert run(7)[:2] != run(8)[:2]


def test_max_steps_truncates():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", max_steps=4, **CHEAP)
    env.reset(seed=0)
    flags = [env.step(1)[2:4] for _ in range(4)]
    assert flags == [(False, False)] * 3 + [(False, True)]


def _to_goal(env):
    """Teleport the agent to a success position of the goal, facing the target."""
    base = env.unwrapped
    k = int(base.goal_nodes[0])
    xy = base.nav.xy[k]
    t = min(base.target_objects(), key=lambda o: np.linalg.norm(o.aabb.center[:2] - xy))
    c = t.aabb.center
    yaw = round(np.rad2deg(np.arctan2(c[1] - xy[1], c[0] - xy[0])) / 30.0) * 30.0
    z = base.sim.config.agent_height + base.sim.config.camera_height
    pitch = float(np.clip(round(np.rad2deg(np.arctan2(z - c[2], np.linalg.norm(c[:2] - xy))) / 30.0) * 30.0, -30, 60))
    r = base.sim.step("Teleport", position=xy, yaw_deg=yaw, horizon=pitch)
    assert r.success, r.error_message


@pytest.mark.parametrize("env_id", ["DSG/ObjectSearch-Kitchen-v0", "DSG/MovedObjectSearch-LivingRoom-v0"])
def test_success_rule_and_spl(env_id):
    env = gym.make(env_id, **CHEAP)
    obs, info = env.reset(seed=2)
    base = env.unwrapped
    assert base.categories[obs["goal"]] == info["goal_category"]
    if "Moved" in env_id:
        assert info["goal_category"] in {o.object_type for o in base.sim.objects() if o.object_id in info["moved_ids"]}
    assert info["shortest_path_length"] >= 0 and len(base.goal_nodes) > 0
    _to_goal(env)
    _, r, term, _, info = env.step(STOP)
    assert term and info["success"] and r == 1.0
    assert info["spl"] == 1.0  # teleported: no path walked, SPL = l / max(l, 0)
    # far away facing the wall: Stop fails
    env.reset(seed=2)
    far = int(np.argmax(base._dist))
    base.sim.step("Teleport", position=base.nav.xy[far], yaw_deg=0.0, horizon=-30.0)
    _, r, term, _, info = env.step(STOP)
    assert term and not info["success"] and r == 0.0 and info["spl"] == 0.0


def test_spl_formula():
    assert spl(True, 2.0, 4.0) == 0.5
    assert spl(True, 2.0, 1.0) == 1.0
    assert spl(False, 2.0, 2.0) == 0.0


def test_reward_shaping_rewards_progress():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", reward_shaping=True, **CHEAP)
    env.reset(seed=3)
    base = env.unwrapped
    node = base.nav.nearest(base.sim.agent_xy)
    d0 = base.distance_to_goal()
    # find a neighbour closer to the goal and step there
    nxt = min(base.nav.neighbors4[node], key=lambda m: base._dist[m])
    dxy = base.nav.xy[nxt] - base.nav.xy[node]
    base.sim.step("Teleport", yaw_deg=float(np.rad2deg(np.arctan2(dxy[1], dxy[0]))))
    _, r, _, _, _ = env.step(ACTIONS.index("MoveAhead"))
    assert r == pytest.approx((d0 - base.distance_to_goal()) - 0.01)
    assert r > 0


def test_change_query_answers():
    env = gym.make("DSG/ChangeQuery-Kitchen-v0", num_moved=3, **CHEAP)
    _, info = env.reset(seed=1)
    moved = info["moved_ids"]
    cand_ids = {c["id"] for c in info["candidates"]}
    assert set(moved) <= cand_ids
    env.unwrapped.submit_answer(moved)
    _, r, term, _, info = env.step(STOP)
    assert term and r == 1.0 and info["answer_f1"] == 1.0 and info["success"]
    env.reset(seed=1)
    env.unwrapped.submit_answer(moved[:1] + [next(iter(cand_ids - set(moved)))])
    _, r, _, _, info = env.step(STOP)
    assert info["answer_precision"] == 0.5 and info["answer_recall"] == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="not candidates"):
        env.unwrapped.submit_answer(["Nothing|+0|+0|+0"])
    # the graph's own answer: the oracle finds the moves, a stale graph finds none
    env.reset(seed=1)
    oracle_ans = graph_answer(env.unwrapped.scene_graph, env.unwrapped.candidates)
    assert answer_scores(oracle_ans, moved)[1] > 0.5
    stale = gym.make("DSG/ChangeQuery-Kitchen-v0", num_moved=3, **{**CHEAP, "graph_source": "stale"})
    stale.reset(seed=1)
    assert graph_answer(stale.unwrapped.scene_graph, stale.unwrapped.candidates) == []


def test_change_query_scores_on_truncation():
    env = gym.make("DSG/ChangeQuery-Bathroom-v0", max_steps=2, **CHEAP)
    env.reset(seed=0)
    env.step(1)
    _, r, term, trunc, info = env.step(1)
    assert trunc and not term and "answer_f1" in info and r == info["answer_f1"]


def test_make_with_module_prefix_registers():
    env = gym.make("tasks:DSG/ObjectSearch-Bedroom-v0", **CHEAP)
    assert env.unwrapped.config.scene == "bedroom"
