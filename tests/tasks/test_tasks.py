"""Every registered DSG id (API checkers, seeding, truncation) and the task rules."""

from __future__ import annotations

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tasks
from dsg_env.envs import ACTIONS
from tasks.change_query import answer_scores, graph_answer
from tasks.object_search import path_direction, spl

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
    # info["scene_graph"] is in info (the default): SceneGraph compares structurally.
    env = gym.make(env_id, render_mode="rgb_array", **CHEAP)
    check_env(env.unwrapped)
    env.close()


def _sb3_check_is_clean(env):
    """SB3's checker passes; its only warnings are the documented advice about 2-D graph arrays and
    the float depth image (see ``dsg_env/graph/encode.py``)."""
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        sb3_check(env.unwrapped, warn=True)
    advice = ("unconventional shape", "observation depth is an image", "observation space depth is an image")
    other = [str(w.message) for w in rec if not any(a in str(w.message) for a in advice)]
    assert other == []


# With the default live "dsg" source a reset of a new layout maps its walkthrough (~20-50 s on 2 cores; later
# resets of that layout load it from the walkthrough map cache). check_env resets a few layouts: one id took
# 97 s at load 3 (2026-12-22), so one id runs in the slow tier and the sweep over every id is opt-in (~25 min).
_ENV_DEFAULTS = pytest.mark.skipif(not os.environ.get("DSG_TEST_ENV_DEFAULTS"),
                                   reason="set DSG_TEST_ENV_DEFAULTS=1: check_env on the live dsg graph of every "
                                          "id takes ~25 min on 2 cores")


@pytest.mark.slow
def test_gymnasium_conventions_check_env_with_defaults():
    # One id with every argument at its default (graph_source="dsg", 96x96): the cold resets map their
    # walkthroughs (slow); the default suite runs test_gymnasium_check_env (every id, the default
    # info_graph=True, oracle graphs); the sweep over every id with defaults is below (opt-in).
    env = gym.make("DSG/ChangeQuery-Kitchen-v0")
    assert env.spec.max_episode_steps == 200 and env.unwrapped.config.graph_source == "dsg"
    check_env(env.unwrapped)
    _sb3_check_is_clean(env)
    env.close()


@pytest.mark.slow
@_ENV_DEFAULTS
@pytest.mark.parametrize("env_id", tasks.ENV_IDS)
def test_gymnasium_conventions_check_env_with_defaults_every_id(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    _sb3_check_is_clean(env)
    env.close()


def test_gymnasium_conventions_registration():
    for env_id in tasks.ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == (200 if "ChangeQuery" in env_id else 500)
    # the registered limit is the env's own max_steps: TimeLimit and the env truncate at the same step
    env = gym.make("DSG/ChangeQuery-v0", **CHEAP)
    assert env.unwrapped.config.max_steps == env.spec.max_episode_steps == 200
    assert gym.make("DSG/ObjectSearch-v0", **CHEAP).unwrapped.config.max_steps == 500
    # gymnasium 1.x idiom: register_envs(tasks) is a no-op that keeps the import
    gym.register_envs(tasks)
    assert "tasks:DSG/ObjectSearch-v0" and gym.make("tasks:DSG/ObjectSearch-v0", **CHEAP).spec.id == \
        "DSG/ObjectSearch-v0"


@pytest.mark.parametrize("env_id", ["DSG/ObjectSearch-Kitchen-v0", "DSG/ChangeQuery-Kitchen-v0"])
def test_sb3_check_env_warns_only_about_2d_graph_arrays(env_id):
    _sb3_check_is_clean(gym.make(env_id, **CHEAP))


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
    env = gym.make(env_id, reward_shaping=False, **CHEAP)  # the Stop terms alone
    obs, info = env.reset(seed=2)
    base = env.unwrapped
    assert base.categories[obs["goal"]] == info["goal_category"]
    if "Moved" in env_id:
        assert info["goal_category"] in {o.object_type for o in base.sim.objects() if o.object_id in info["moved_ids"]}
    assert info["shortest_path_length"] >= 0 and len(base.goal_nodes) > 0
    _to_goal(env)
    _, r, term, _, info = env.step(STOP)
    assert term and info["success"] and r == 2.5  # the default success_reward
    assert info["spl"] == 1.0  # teleported: no path walked, SPL = l / max(l, 0)
    # far away facing the wall: Stop fails
    env.reset(seed=2)
    far = int(np.argmax(base._dist))
    base.sim.step("Teleport", position=base.nav.xy[far], yaw_deg=0.0, horizon=-30.0)
    _, r, term, _, info = env.step(STOP)
    assert term and not info["success"] and r == -1.0 and info["spl"] == 0.0  # the failed-Stop penalty


def test_default_reward_is_the_training_recipe():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP)
    base = env.unwrapped
    assert (base.reward_shaping, base.success_reward, base.failed_stop_penalty, base.step_penalty,
            base.failed_action_penalty) == (True, 2.5, 1.0, 0.01, 0.05)
    assert (base.heading_shaping, base.path_cue) == (0.5, True)
    env.reset(seed=2)
    phi0 = base.potential()
    far = int(np.argmax(base._dist))
    base.sim.step("Teleport", position=base.nav.xy[far], yaw_deg=0.0, horizon=-30.0)
    _, r, term, _, info = env.step(STOP)  # a failed Stop: potential difference, step penalty and the penalty
    assert term and not info["success"]
    assert r == pytest.approx((base.potential() - phi0) - 0.01 - 1.0)
    assert base.potential() == pytest.approx(-(base.distance_to_goal() + 0.5 * base.heading_error()))
    with pytest.raises(ValueError, match="failed_stop_penalty"):
        gym.make("DSG/ObjectSearch-Kitchen-v0", failed_stop_penalty=-1.0, **CHEAP)


def test_failed_stop_goes_on_when_asked_and_success_still_ends():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", failed_stop_ends=False, reward_shaping=False, **CHEAP)
    env.reset(seed=2)
    base = env.unwrapped
    far = int(np.argmax(base._dist))
    base.sim.step("Teleport", position=base.nav.xy[far], yaw_deg=0.0, horizon=-30.0)
    _, r, term, trunc, info = env.step(STOP)
    assert r == -1.0 and not term and not trunc and not info["success"]
    env.step(ACTIONS.index("RotateLeft"))  # the episode goes on
    _to_goal(env)
    _, r, term, _, info = env.step(STOP)
    assert term and info["success"] and r == 2.5


def test_failed_action_penalty_for_an_action_that_changes_nothing():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", reward_shaping=False, **CHEAP)
    env.reset(seed=2)
    base = env.unwrapped
    base.sim.step("Teleport", horizon=float(base.sim.config.max_horizon))  # at the pitch limit
    _, r, _, _, info = env.step(ACTIONS.index("LookDown"))
    assert not info["last_action_success"] and r == pytest.approx(-0.05)
    _, r, _, _, info = env.step(ACTIONS.index("LookUp"))  # a pitch change is free
    assert info["last_action_success"] and r == 0.0
    with pytest.raises(ValueError, match="failed_action_penalty"):
        gym.make("DSG/ObjectSearch-Kitchen-v0", failed_action_penalty=-1.0, **CHEAP)


def test_spl_formula():
    assert spl(True, 2.0, 4.0) == 0.5
    assert spl(True, 2.0, 1.0) == 1.0
    assert spl(False, 2.0, 2.0) == 0.0


def test_reward_shaping_rewards_progress():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", reward_shaping=True, heading_shaping=0.0, **CHEAP)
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


def _shaping(env, action):
    """The shaping term of one step (the reward plus the step penalty; no Stop, no failed action)."""
    _, r, _, _, info = env.step(ACTIONS.index(action))
    assert info["last_action_success"]
    return r + env.unwrapped.step_penalty


def test_shaping_is_potential_based_and_credits_a_turn_toward_the_path():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP)
    env.reset(seed=3)
    base = env.unwrapped
    # a loop back to the same state (12 turns of 30 degrees, then a step out and back) sums to 0
    loop = ["RotateLeft"] * 12
    node = base.nav.nearest(base.sim.agent_xy)
    assert base.nav.neighbors4[node]
    m = base.nav.neighbors4[node][0]
    dxy = base.nav.xy[m] - base.nav.xy[node]
    base.sim.step("Teleport", yaw_deg=float(np.rad2deg(np.arctan2(dxy[1], dxy[0]))))
    base._phi_prev = base.potential()
    loop += ["MoveAhead"] + ["RotateLeft"] * 6 + ["MoveAhead"] + ["RotateLeft"] * 6
    terms = [_shaping(env, a) for a in loop]
    assert np.allclose(base.sim.agent_xy, base.nav.xy[node], atol=1e-6)
    assert sum(terms) == pytest.approx(0.0, abs=1e-9)
    assert max(abs(t) for t in terms) > 0.01  # the terms themselves are not all zero
    # facing away from the next step of the path, a turn back toward it earns the heading term
    v = path_direction(base.nav, base._dist4, base.sim.agent_xy, [o.aabb for o in base.target_objects()])
    away = float(np.rad2deg(np.arctan2(-v[1], -v[0])))
    base.sim.step("Teleport", yaw_deg=away)
    base._phi_prev = base.potential()
    assert base.heading_error() == pytest.approx(1.0, abs=1e-6)
    gain = _shaping(env, "RotateLeft")
    assert gain == pytest.approx(0.5 * (1 - np.cos(np.deg2rad(30))) / 2, abs=1e-6)
    with pytest.raises(ValueError, match="heading_shaping"):
        gym.make("DSG/ObjectSearch-Kitchen-v0", heading_shaping=-1.0, **CHEAP)


def test_path_cue_leads_to_the_goal_with_the_graph_and_is_empty_without():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP)
    obs, _ = env.reset(seed=4)
    assert env.observation_space["goal_path"].contains(obs["goal_path"])
    # follow the cue: turn toward its bearing, MoveAhead, Stop at its end (a policy on the cue alone)
    for _ in range(60):
        d, c, s, present, failed = obs["goal_path"]
        assert present == 1.0 and failed == 0.0
        ang = np.rad2deg(np.arctan2(s, c))
        a = "RotateLeft" if ang > 15 else "RotateRight" if ang < -15 else "Stop" if d == 0 else "MoveAhead"
        obs, _, term, _, info = env.step(ACTIONS.index(a))
        if a == "Stop":
            break
    assert term and info["success"]
    none = gym.make("DSG/ObjectSearch-Kitchen-v0", **{**CHEAP, "graph_source": "none"})
    obs, _ = none.reset(seed=4)
    assert not obs["goal_path"].any()
    none.unwrapped.sim.step("Teleport", horizon=float(none.unwrapped.sim.config.max_horizon))
    obs, *_ = none.step(ACTIONS.index("LookDown"))  # fails at the pitch limit: the last column says so
    assert obs["goal_path"].tolist() == [0, 0, 0, 0, 1]
    assert "goal_path" not in gym.make("DSG/ObjectSearch-Kitchen-v0", path_cue=False, **CHEAP).observation_space.spaces


def test_explore_cue_walks_through_every_viewpoint_then_starts_over():
    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", **CHEAP)
    base = env.unwrapped
    obs, _ = env.reset(seed=4)
    assert env.observation_space["explore_path"].contains(obs["explore_path"])
    views = base._views
    assert len(views) > 2 and base.nav.xy[views[0]] == pytest.approx(base.nav.xy[base.nav.nearest(base.sim.agent_xy)])
    # every grid node lies within explore_spacing of a viewpoint (the farthest-point cover)
    d = np.linalg.norm(base.nav.xy[:, None] - base.nav.xy[views][None], axis=-1).min(1)
    assert d.max() <= base.explore_spacing
    left = [len(base._unvisited)]
    for _ in range(400):  # follow the cue alone: turn toward its bearing, MoveAhead
        dist, c, s_, present = obs["explore_path"]
        assert present == 1.0
        ang = np.rad2deg(np.arctan2(s_, c))
        obs, *_ = env.step(ACTIONS.index("RotateLeft" if ang > 15 else "RotateRight" if ang < -15 else "MoveAhead"))
        left.append(len(base._unvisited))
        if left[-1] > left[-2]:
            break
    drops = np.diff(left)
    assert (drops[:-1] <= 0).all() and left[-1] == len(views) - 1, "visits them all, then starts over"
    # the task without the cue, and ObjectSearch's default
    assert "explore_path" not in gym.make("DSG/MovedObjectSearch-Kitchen-v0", explore_cue=False,
                                          **CHEAP).observation_space.spaces
    assert "explore_path" not in gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP).observation_space.spaces
    with pytest.raises(ValueError, match="explore_spacing"):
        gym.make("DSG/MovedObjectSearch-Kitchen-v0", explore_spacing=0.0, **CHEAP)


def test_explore_shaping_credits_following_explore_path_only_while_no_goal_node_shows():
    def walk(graph_source, steps=60, **kw):
        """Rewards of two envs, explore_shaping at its default and 0, following the explore cue."""
        envs = [gym.make("DSG/MovedObjectSearch-Kitchen-v0", **{**CHEAP, "graph_source": graph_source, **kw}),
                gym.make("DSG/MovedObjectSearch-Kitchen-v0", explore_shaping=0.0,
                         **{**CHEAP, "graph_source": graph_source, **kw})]
        obs = [e.reset(seed=4)[0] for e in envs]
        out = []
        for _ in range(steps):
            _, c, s_, present = obs[0]["explore_path"]
            assert present == 1.0
            ang = np.rad2deg(np.arctan2(s_, c))
            a = ACTIONS.index("RotateLeft" if ang > 15 else "RotateRight" if ang < -15 else "MoveAhead")
            res = [e.step(a) for e in envs]
            np.testing.assert_array_equal(res[0][0]["explore_path"], res[1][0]["explore_path"])
            out.append((ACTIONS[a], abs(c - 1.0) < 1e-6, res[0][1] - res[1][1], obs[0]["goal_path"][3]))
            obs = [r[0] for r in res]
        assert envs[0].unwrapped.explore_shaping == 1.0 and envs[1].unwrapped.explore_shaping == 0.0
        return out

    steps = walk("none")  # no goal node ever: every step along the cue is credited
    moves = [d for a, aligned, d, _ in steps if a == "MoveAhead" and aligned]
    turns = [d for a, _, d, _ in steps if a != "MoveAhead"]
    # a grid step down the path facing it: 0.25 m, less the heading term where the path turns 90 degrees there
    assert len(moves) > 5 and np.isin(np.round(moves, 9), [0.25, 0.0]).all() and np.mean(np.isclose(moves, 0.25)) > 0.7
    assert turns and all(d > 0 for d in turns)  # a turn toward the path's next step (the heading term)
    # with a goal node in the graph (the oracle's) the explore cue earns nothing
    assert all(present == 1.0 and d == 0.0 for _, _, d, present in walk("oracle", steps=20))
    assert gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP).unwrapped.explore_shaping == 0.0
    assert gym.make("DSG/MovedObjectSearch-Kitchen-v0", explore_cue=False, **CHEAP).unwrapped.explore_shaping == 0.0
    with pytest.raises(ValueError, match="explore_shaping"):
        gym.make("DSG/ObjectSearch-Kitchen-v0", explore_shaping=1.0, **CHEAP)


def test_graph_fresh_marks_the_steps_whose_frame_the_graph_holds():
    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", failed_stop_ends=False, **CHEAP)
    base = env.unwrapped
    calls = []  # step_count at each frame the source is given
    observe = base.source.observe
    base.source.observe = lambda sim, frame: (calls.append(base.step_count), observe(sim, frame))[1]
    obs, _ = env.reset(seed=4)
    assert env.observation_space["graph_fresh"].contains(obs["graph_fresh"]) and obs["graph_fresh"][0] == 1.0
    assert calls == [0]  # the reset's frame
    fresh = []
    for t in range(1, 13):
        obs, *_ = env.step(STOP if t == 10 else ACTIONS.index("RotateLeft"))  # a failed Stop goes on here
        fresh.append(obs["graph_fresh"][0] == 1.0)
    assert [t for t, f in enumerate(fresh, 1) if f] == calls[1:] == [5]  # step 10, a Stop, takes no frame
    assert "graph_fresh" not in gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP).observation_space.spaces
    assert "graph_fresh" not in gym.make("DSG/MovedObjectSearch-Kitchen-v0", fresh_cue=False,
                                         **CHEAP).observation_space.spaces


def test_path_cue_kept_between_graph_updates_equals_a_fresh_one():
    # the cue skips re-reading a graph it has read; after every step (a relocation event at step 2,
    # graph updates every 3 steps) it must equal the cue computed from scratch
    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", **{**CHEAP, "events": (2,), "graph_every": 3}).unwrapped
    obs, _ = env.reset(seed=6)
    for t, a in enumerate([1, 0, 0, 2, 0, 1, 0, 0]):
        env._cue_key = env._cue_graph = None
        np.testing.assert_array_equal(obs["goal_path"], env._path_cue(), err_msg=f"step {t}")
        obs, *_ = env.step(a)


def test_gymnasium_conventions_change_query_answers_through_step_in_a_vector_env():
    # A scripted policy (it reads the moved ids from info: an oracle) answers with the answer actions
    # only, through step(), in a gymnasium vector env.
    n_base = len(ACTIONS)
    venv = gym.make_vec("DSG/ChangeQuery-Kitchen-v0", num_envs=2, vectorization_mode="sync", num_moved=2, **CHEAP)
    assert venv.single_action_space.n == n_base + 48
    obs, info = venv.reset(seed=[3, 4])
    todo = []
    for i in range(2):
        slots = [k for k, c in enumerate(info["candidates"][i]) if c["id"] in set(info["moved_ids"][i])]
        assert len(slots) == 2 and obs["candidate_mask"][i].sum() == len(info["candidates"][i])
        todo.append([n_base + k for k in slots] + [STOP])
    for t in range(3):
        obs, reward, term, trunc, info = venv.step(np.array([todo[0][t], todo[1][t]]))
        if t < 2:
            assert not term.any() and obs["answer"].sum(axis=1).tolist() == [t + 1, t + 1]
    assert term.all() and reward.tolist() == [1.0, 1.0] and info["success"].all()
    assert [sorted(a) for a in info["answer"]] == [sorted(m) for m in info["moved_ids"]]
    venv.close()
    # Marking toggles; an empty slot is a failed no-op; a wrong answer scores below 1.
    env = gym.make("DSG/ChangeQuery-Kitchen-v0", num_moved=1, **CHEAP)
    obs, info = env.reset(seed=3)
    n = len(info["candidates"])
    moved_slot = next(k for k, c in enumerate(info["candidates"]) if c["id"] in info["moved_ids"])
    other = (moved_slot + 1) % n
    obs, *_, info = env.step(n_base + other)
    obs, *_, info = env.step(n_base + other)  # unmarked again
    assert obs["answer"].sum() == 0 and info["answer_marks"] == []
    *_, info = env.step(n_base + 47)
    assert not info["last_action_success"]
    env.step(n_base + other)
    _, r, term, _, info = env.step(STOP)
    assert term and r == 0.0 and info["answer"] == [info["candidates"][other]["id"]]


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


def test_node_feature_names_and_goal_column_in_the_env():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", **CHEAP)
    obs, info = env.reset(seed=1)
    base = env.unwrapped
    names = base.node_feature_names
    assert len(names) == obs["node_feats"].shape[1] == env.observation_space["node_feats"].shape[1]
    col = {n: i for i, n in enumerate(names)}
    n = int(obs["node_mask"].sum())
    slots = base.encoder.slot_ids(info["scene_graph"], base.sim.camera_pose())
    labels = [info["scene_graph"].nx.nodes[s]["label"] for s in slots]
    goal = obs["node_feats"][:n, col["goal"]]
    np.testing.assert_array_equal(goal, [float(lab == info["goal_category"]) for lab in labels])
    assert goal.sum() >= 1  # the oracle graph holds the target
    # the category column of the goal's name agrees with the flag
    np.testing.assert_array_equal(obs["node_feats"][:n, col[f"category={info['goal_category']}"]], goal)
    world = gym.make("DSG/ObjectSearch-Kitchen-v0", node_frame="world", **CHEAP)
    assert world.unwrapped.node_feature_names[col["distance"]:col["distance"] + 3] == ("x", "y", "z")
    with pytest.raises(ValueError, match="node_frame"):
        gym.make("DSG/ObjectSearch-Kitchen-v0", node_frame="polar", **CHEAP)
    env.close()
    world.close()


def test_goal_nodes_of_a_room_seen_before_come_from_the_cache_and_equal_a_fresh_search(monkeypatch):
    import tasks.object_search as object_search

    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", **CHEAP).unwrapped
    env.reset(seed=4)
    first = (env.goal_category, env.goal_nodes.copy())
    renders = []
    real = type(env.sim).render_pose
    monkeypatch.setattr(type(env.sim), "render_pose", lambda s, *a, **k: renders.append(1) or real(s, *a, **k))
    env.reset(seed=4)
    assert (env.goal_category, env.goal_nodes.tolist()) == (first[0], first[1].tolist())
    hit = len(renders)
    env._goal_cache.clear()  # the same search without the cache
    env.reset(seed=4)
    assert env.goal_nodes.tolist() == first[1].tolist() and len(renders) > hit
    monkeypatch.setattr(object_search, "GOAL_CACHE_SIZE", 1)
    env.reset(seed=5)
    assert len(env._goal_cache) == 1  # bounded


def _episodes(env, seeds, steps=4):
    """Observations and rewards of a few resets (each with a few fixed actions) of ``env``."""
    out = []
    for s in seeds:
        obs, info = env.reset(seed=s)
        out.append((obs, info["goal_category"], env.unwrapped.goal_nodes.tolist()))
        for a in (0, 1, 0, STOP)[:steps]:
            obs, r, term, trunc, _ = env.step(a)
            out.append((obs, r, term, trunc))
    return out


def test_layout_scene_nav_and_goal_view_caches_give_the_uncached_episodes():
    # one layout, relocated anew each episode: the scene, nav-grid and view caches are hit, and the
    # episodes are those of an env that builds everything afresh
    kw = {**CHEAP, "scene": "FloorPlan1", "failed_stop_ends": False}
    cached = gym.make("DSG/ObjectSearch-Kitchen-v0", **kw)
    fresh = gym.make("DSG/ObjectSearch-Kitchen-v0", goal_view_cache=False, simulator_settings={"scene_cache": 0}, **kw)
    seeds = [3, 4, 5, 3, 6]
    a, b = _episodes(cached, seeds), _episodes(fresh, seeds)
    base = cached.unwrapped
    base._goal_cache.clear()  # the next search goes through the view cache alone
    a += _episodes(cached, [4], 0)
    b += _episodes(fresh, [4], 0)
    for x, y in zip(a, b, strict=True):
        for k in x[0]:
            np.testing.assert_array_equal(x[0][k], y[0][k], err_msg=k)
        assert x[1:] == y[1:]
    assert len(base._view_cache) > 0 and not fresh.unwrapped._view_cache
    assert len(base.sim._scenes) == 1 and not fresh.unwrapped.sim._scenes and len(base._nav_cache) == 1
    cached.close()
    fresh.close()


def test_view_keys_keep_every_object_a_ray_to_the_target_can_meet():
    from dsg_env.geometry import yaw_pitch_pose
    from tasks.object_search import _ViewKeys

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", scene="FloorPlan1", **CHEAP).unwrapped
    env.reset(seed=0)
    objs = env.sim.objects()
    vk = _ViewKeys(env, objs)
    target = next(o for o in objs if o.pickupable)
    xy = env.nav.xy[env.nav.nodes_near_boxes([target.aabb], 1.0)[0]]
    d = target.aabb.center[:2] - xy
    T = yaw_pitch_pose([xy[0], xy[1], env.sim.config.camera_z], float(np.rad2deg(np.arctan2(d[1], d[0]))), 30.0)
    rel = set(vk.relevant(T, target.instance_id).tolist())
    f = env.sim.render_pose(T, want_rgb=False)
    ids = {o.instance_id: k for k, o in enumerate(objs)}
    # every object seen around the target's own pixels, no deeper than the target, is kept; not all objects are
    mine = f.instance == target.instance_id
    assert mine.any()
    rows, cols = np.nonzero(mine)
    box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    near = f.instance[box][f.depth[box] <= f.depth[mine].max()]
    assert {ids[int(i)] for i in np.unique(near) if int(i) in ids} <= rel
    assert ids[target.instance_id] in rel and len(rel) < len(objs)
    assert vk.key(T, target.instance_id) == _ViewKeys(env, objs).key(T, target.instance_id)
