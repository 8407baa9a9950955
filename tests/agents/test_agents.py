"""Planner, random agent, graph extractor, PPO, vector envs, evaluation and the CLI."""

from __future__ import annotations

import importlib.util
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import tasks  # noqa: F401
from agents.evaluate import evaluate_sources, run_episodes
from agents.planner import GraphPlannerAgent
from agents.random_agent import RandomAgent

CHEAP = {"width": 64, "height": 64}


def _extract(ex, space, obs):
    """The extractor's features of one observation (a batch of one, no gradients)."""
    from stable_baselines3.common.preprocessing import preprocess_obs

    t = {k: torch.as_tensor(np.asarray(v))[None] for k, v in obs.items()}
    with torch.no_grad():
        return ex(preprocess_obs(t, space))


def _episode(env, agent, seed):
    obs, info = env.reset(seed=seed)
    agent.reset(obs, info)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(agent.act(obs, info))
        done = term or trunc
    return info


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planner_reaches_a_static_target_with_the_oracle(seed):
    env = gym.make("DSG/ObjectSearch-v0", graph_source="oracle", graph_every=1, scene="FloorPlan1", num_moved=0,
                   **CHEAP)
    info = _episode(env, GraphPlannerAgent(env), seed)
    assert info["success"] and info["spl"] > 0.5
    assert info["step"] < 100


def test_stale_graph_hurts_the_planner_on_moved_targets():
    seeds = range(8)
    res = {s: [_episode(e, GraphPlannerAgent(e), k)["success"]
               for e in [gym.make("DSG/MovedObjectSearch-Kitchen-v0", graph_source=s, graph_every=1, **CHEAP)]
               for k in seeds] for s in ("oracle", "stale")}
    assert np.mean(res["oracle"]) >= 0.75
    assert np.mean(res["oracle"]) > np.mean(res["stale"])


def test_planner_explores_without_a_graph():
    env = gym.make("DSG/ObjectSearch-Bathroom-v0", graph_source="none", max_steps=80, **CHEAP)
    agent = GraphPlannerAgent(env)
    info = _episode(env, agent, 0)
    assert info["step"] == 80 and not info["success"]
    assert len(agent.visited_views) >= 2  # it walked between viewpoints
    xy = np.array([t[:2] for t in env.unwrapped.trajectory])
    assert np.ptp(xy, axis=0).max() > 0.5


def test_random_agent_is_seeded():
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="none", max_steps=20, **CHEAP)
    a = [RandomAgent(env.action_space, seed=3).act() for _ in range(1)]
    r1, r2 = RandomAgent(env.action_space, seed=3), RandomAgent(env.action_space, seed=3)
    assert [r1.act() for _ in range(30)] == [r2.act() for _ in range(30)]
    assert all(0 <= x < env.action_space.n for x in a)
    with pytest.raises(ValueError, match="stop_prob"):
        RandomAgent(env.action_space, stop_prob=2.0)


def test_extractor_ignores_padding_and_sees_the_goal():

    from agents.extractors import SceneGraphExtractor

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", **CHEAP)
    obs, _ = env.reset(seed=0)
    space = env.observation_space
    torch.manual_seed(0)
    ex = SceneGraphExtractor(space, features_dim=32)

    def feats(o):
        return _extract(ex, space, o)

    base = feats(obs)
    assert base.shape == (1, 32)
    n = int(obs["node_mask"].sum())
    assert n < len(obs["node_mask"])
    noisy = dict(obs)
    noisy["node_feats"] = obs["node_feats"].copy()
    noisy["node_feats"][n:] = 5.0  # padded slots must not matter
    assert torch.allclose(base, feats(noisy), atol=1e-5)
    other = dict(obs)
    other["goal"] = (int(obs["goal"]) + 1) % space["goal"].n
    assert not torch.allclose(base, feats(other))
    cut = dict(obs)
    cut["edge_mask"] = np.zeros_like(obs["edge_mask"])
    assert not torch.allclose(base, feats(cut))  # edges carry messages


def test_goal_summary_is_the_nearest_goal_node_in_the_egocentric_frame():
    from agents.extractors import SceneGraphExtractor

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", **CHEAP)
    obs, _ = env.reset(seed=0)
    names = list(env.unwrapped.node_feature_names)
    ex = SceneGraphExtractor(env.observation_space, features_dim=32, feature_names=names)
    assert ex.summary_cols == SceneGraphExtractor(env.observation_space, features_dim=32).summary_cols
    col = {c: names.index(c) for c in ("goal", "distance", "bearing_cos", "bearing_sin", "height")}
    x, m = obs["node_feats"], obs["node_mask"]
    goal_rows = np.flatnonzero((m > 0) & (x[:, col["goal"]] > 0.5))
    assert len(goal_rows)
    near = goal_rows[np.argmin(x[goal_rows, col["distance"]])]
    t = {k: torch.as_tensor(np.asarray(obs[k]))[None] for k in ("node_feats", "node_mask")}
    want = [x[near, col["distance"]] / 20.0, 1 - min(x[near, col["distance"]], 2.0) / 2.0, x[near, col["bearing_cos"]],
            x[near, col["bearing_sin"]],
            x[near, col["height"]], 1.0]
    assert np.allclose(ex.goal_features(t)[0].numpy(), want, atol=1e-6)
    # a node marked missing (where a moved object was) is no goal: the summary skips it
    ms = names.index("state=missing")
    gone = {k: v.clone() for k, v in t.items()}
    gone["node_feats"][0, near, ms] = 1.0
    rest = [r for r in goal_rows if r != near]
    got = ex.goal_features(gone)[0].numpy()
    if rest:
        nxt = rest[int(np.argmin(x[rest, col["distance"]]))]
        assert got[0] == pytest.approx(x[nxt, col["distance"]] / 20.0, abs=1e-6) and got[-1] == 1.0
    else:
        assert not got.any()
    gone["node_feats"][0, goal_rows, ms] = 1.0
    assert not ex.goal_features(gone).any()
    t["node_feats"][0, goal_rows, col["goal"]] = 0.0  # no goal node: all zeros
    assert not ex.goal_features(t).any()
    assert not hasattr(SceneGraphExtractor(env.observation_space, use_depth=False), "cnn")
    with pytest.raises(ValueError, match="goal_summary"):
        SceneGraphExtractor(env.observation_space, feature_names=names[:-1])


def test_extractor_without_message_passing_reads_the_graph_through_the_goal_summary():
    # the recipe's network (agents.ppo.POLICY_DEFAULTS): no message passing, no depth CNN

    from agents.extractors import SceneGraphExtractor

    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", **CHEAP)
    obs, _ = env.reset(seed=0)
    space, names = env.observation_space, list(env.unwrapped.node_feature_names)
    torch.manual_seed(0)
    ex = SceneGraphExtractor(space, features_dim=32, feature_names=names, use_graph=False, use_depth=False)
    assert not any(hasattr(ex, m) for m in ("node_in", "msg", "cnn"))
    full = SceneGraphExtractor(space, features_dim=32, feature_names=names, use_depth=False)
    assert sum(p.numel() for p in ex.parameters()) < sum(p.numel() for p in full.parameters())

    def feats(o):
        return _extract(ex, space, o)

    base = feats(obs)
    assert base.shape == (1, 32)
    x, m = obs["node_feats"], obs["node_mask"]
    g, d, c = names.index("goal"), names.index("distance"), names.index("bearing_cos")
    goal_rows = np.flatnonzero((m > 0) & (x[:, g] > 0.5))
    other_rows = np.flatnonzero((m > 0) & (x[:, g] < 0.5))
    assert len(goal_rows) and len(other_rows)
    near = goal_rows[np.argmin(x[goal_rows, d])]
    moved = dict(obs, node_feats=x.copy())
    moved["node_feats"][near, c] = -moved["node_feats"][near, c] - 0.5  # the goal node is elsewhere
    assert not torch.allclose(base, feats(moved))
    other = dict(obs, node_feats=x.copy())
    other["node_feats"][other_rows, c] = 0.3  # other nodes do not reach this network
    assert torch.allclose(base, feats(other), atol=1e-6)
    empty = dict(obs, node_mask=np.zeros_like(m))  # graph_source="none": the summary is zeros
    assert not torch.allclose(base, feats(empty))
    # the task's path cue reaches the head too (use_path, on by default), and only when asked for
    assert space["goal_path"].shape == (5,)
    turned = dict(obs, goal_path=obs["goal_path"] * np.array([1, -1, -1, 1, 1], np.float32))
    assert turned["goal_path"][3] == 1.0 and not torch.allclose(base, feats(turned))
    blind = SceneGraphExtractor(space, features_dim=32, feature_names=names, use_graph=False, use_depth=False,
                                use_path=False)
    assert torch.allclose(_extract(blind, space, obs), _extract(blind, space, turned))


def test_ppo_learns_saves_and_loads(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from agents.ppo import PPOAgent, train

    model = train("DSG/ObjectSearch-Kitchen-v0", 128, graph_source="oracle", log_dir=str(tmp_path), progress=False,
                  n_envs=1, vec="dummy", scene="FloorPlan1", max_steps=40,
                  ppo_kwargs={"n_steps": 64, "batch_size": 32, "n_epochs": 1}, **CHEAP)
    assert (tmp_path / "model.zip").exists() and (tmp_path / "progress.csv").exists()
    assert (tmp_path / "model.policy.pt").exists()  # the weights-only copy (see test_sb3_model_loads_weights_only)
    if importlib.util.find_spec("tensorboard"):
        assert list(tmp_path.glob("events.out.tfevents.*"))
    loaded = PPO.load(tmp_path / "model.zip", device="cpu")
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", scene="FloorPlan1", max_steps=40, **CHEAP)
    obs, _ = env.reset(seed=0)
    agent = PPOAgent(loaded)
    keys = list(loaded.observation_space.spaces)
    a1, _ = model.predict({k: obs[k] for k in keys}, deterministic=True)
    assert agent.act(obs) == int(a1)


@pytest.mark.slow
def test_cli_train_with_subproc_workers_evaluates_in_the_parent(tmp_path, capsys):
    # spawned workers register the ids themselves; the final evaluation runs in this process (the
    # NamespaceNotFound of issue 17) and the eval / checkpoint callbacks write their files
    from dsg_env.cli import main

    out = tmp_path / "run"
    rc = main(["agents", "train", "--steps", "256", "--n-envs", "2", "--vec", "subproc", "--n-steps", "64",
               "--batch-size", "32", "--n-epochs", "1", "--eval-every", "128", "--eval-episodes", "1",
               "--checkpoint-every", "128", "--no-progress", "--log-dir", str(out),
               "--env", "max_steps=20", "width=48", "height=48"])
    assert rc == 0
    assert (out / "model.zip").exists() and (out / "evaluations.npz").exists()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["ppo_128_steps.zip", "ppo_256_steps.zip"]
    text = capsys.readouterr().out
    res = json.loads(text[text.index("{"):])
    assert res["episodes"] == 1 and 0.0 <= res["success"] <= 1.0
    assert main(["agents", "train", "--lr", "-1", "--log-dir", str(out)]) == 2


def test_task_eval_callback_logs_success_and_spl_on_fixed_seeds():
    from agents.ppo import TaskEvalCallback, make_ppo, make_vec_env

    kw = {"graph_source": "oracle", "scene": "FloorPlan1", "max_steps": 15, **CHEAP}
    model = make_ppo(make_vec_env("DSG/ObjectSearch-Kitchen-v0", 1, 0, "dummy", **kw), n_steps=32, batch_size=32,
                     n_epochs=1, features_dim=32)
    cb = TaskEvalCallback(make_vec_env("DSG/ObjectSearch-Kitchen-v0", 1, 0, "dummy", **kw), n_eval_episodes=2,
                          eval_freq=32, verbose=0)
    model.learn(64, callback=cb)
    assert [h["timesteps"] for h in cb.history] == [32, 64]
    for h in cb.history:
        assert 0.0 <= h["spl"] <= h["success"] <= 1.0 and h["length"] <= 15


def test_task_eval_callback_warns_about_env_types_only_where_a_vec_wrapper_differs():
    # SB3 warns when the training and eval VecEnv classes differ; an in-process eval env beside
    # SubprocVecEnv workers is deliberate, so only a VecEnvWrapper (VecNormalize, ...) keeps the warning
    import warnings

    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents.ppo import TaskEvalCallback, make_ppo, make_vec_env

    class OtherVecEnv(DummyVecEnv):  # another VecEnv class, as SubprocVecEnv is to DummyVecEnv
        pass

    kw = {"graph_source": "oracle", "scene": "FloorPlan1", "max_steps": 5, **CHEAP}
    model = make_ppo(make_vec_env("DSG/ObjectSearch-Kitchen-v0", 1, 0, "dummy", **kw), n_steps=8, batch_size=8,
                     n_epochs=1, features_dim=16)
    plain = make_vec_env("DSG/ObjectSearch-Kitchen-v0", 1, 0, "dummy", **kw)
    for eval_env, warned in ((OtherVecEnv([lambda: plain.envs[0]]), False), (VecNormalize(plain, norm_obs=False), True)):
        cb = TaskEvalCallback(eval_env, n_eval_episodes=1, eval_freq=8, verbose=0)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            cb.init_callback(model)
        assert any("not of the same type" in str(w.message) for w in rec) == warned


@pytest.mark.slow
def test_subproc_and_async_vector_envs():
    from agents.ppo import make_vec_env

    venv = make_vec_env("DSG/ObjectSearch-Bathroom-v0", n_envs=2, vec="subproc", graph_source="oracle", **CHEAP)
    obs = venv.reset()
    assert obs["node_feats"].shape[0] == 2
    obs, r, done, infos = venv.step(np.array([0, 1]))
    assert r.shape == (2,)
    venv.close()
    envs = gym.make_vec("DSG/ObjectSearch-Bathroom-v0", num_envs=2, vectorization_mode="async",
                        graph_source="oracle", info_graph=False, **CHEAP)
    obs, _ = envs.reset(seed=0)
    assert obs["rgb"].shape == (2, 64, 64, 3)
    envs.step(np.array([0, 1]))
    envs.close()


def test_evaluation_report_and_cli(tmp_path):
    rep = evaluate_sources("DSG/MovedObjectSearch-Bathroom-v0", ["oracle", "none"], 2, progress=False,
                           env_kwargs={"max_steps": 60, **CHEAP})
    s = rep["summary"]
    assert s["oracle"]["node_f1"] == 1.0 and s["none"]["node_f1"] == 0.0
    assert s["none"]["success"] == 0.0 and s["none"]["length"] == 60
    recs = run_episodes("DSG/MovedObjectSearch-Bathroom-v0", "oracle", [0, 1], env_kwargs={"max_steps": 60, **CHEAP})
    assert [r["success"] for r in recs] == [r["success"] for r in rep["episodes_detail"]["oracle"]]

    from dsg_env.cli import main

    out = tmp_path / "eval"
    rc = main(["agents", "eval", "--task", "DSG/ObjectSearch-Bathroom-v0", "--graph-sources", "oracle,stale",
               "--episodes", "2", "--out", str(out), "--env", "max_steps=60", "width=64", "height=64"])
    assert rc == 0
    data = json.loads((out / "agents_eval.json").read_text())
    assert set(data["summary"]) == {"oracle", "stale"} and (out / "agents_eval.png").stat().st_size > 1000
    assert main(["agents", "eval", "--graph-sources", "magic", "--out", str(out)]) == 2


def test_rllib_helper_needs_ray():
    from agents.rllib import register_rllib_envs

    try:
        from ray import tune  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="distributed"):
            register_rllib_envs()
        return
    assert "DSG/ObjectSearch-v0" in register_rllib_envs()  # pragma: no cover - ray is an optional extra


def test_sb3_model_loads_weights_only(tmp_path, capsys):
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.evaluate import make_agent
    from agents.ppo import POLICY_DEFAULTS, PPOAgent, load_policy, make_ppo, save_model
    from dsg_env.envs.wrappers import DropKeys

    def make():
        return DropKeys(gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", scene="FloorPlan1",
                                 max_steps=40, info_graph=False, **CHEAP), ("rgb",))

    model = make_ppo(DummyVecEnv([make]), seed=3, features_dim=32)
    path = save_model(model, tmp_path / "run" / "model.zip")
    assert path.exists() and (tmp_path / "run" / "model.policy.pt").exists()
    fx = json.loads((tmp_path / "run" / "model.policy.json").read_text())["features_extractor_kwargs"]
    assert fx == {"features_dim": 32, **POLICY_DEFAULTS, "feature_names": list(make().unwrapped.node_feature_names)}
    env = gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="oracle", scene="FloorPlan1", max_steps=40, **CHEAP)
    obs, _ = env.reset(seed=0)
    keys = list(model.observation_space.spaces)
    want, _ = model.predict({k: obs[k] for k in keys}, deterministic=True)
    # The zip is never unpickled when the weights are there: a zip that is not even a zip loads fine.
    path.write_bytes(b"not a zip: PPO.load would fail")
    policy = load_policy(path, env)
    assert PPOAgent(policy).act(obs) == int(want)
    assert make_agent("ppo", env, model_path=str(path)).act(obs) == int(want)
    # Without the weights file the zip is what loads (PPO.load, pickled: the documented fallback).
    other = tmp_path / "model.zip"
    model.save(str(other))
    assert PPOAgent(load_policy(other, env)).act(obs) == int(want)
    # The CLI says what loading a zip means.
    from dsg_env.cli import main

    with pytest.raises(SystemExit):
        main(["agents", "eval", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "runs pickled code: load only files you trust" in help_text


def test_training_envs_drop_only_the_keys_the_policy_does_not_read():
    from agents.extractors import READABLE_KEYS, SceneGraphExtractor
    from agents.ppo import POLICY_DEFAULTS, make_vec_env, unused_keys

    drop = unused_keys()
    read = SceneGraphExtractor.keys_read(**POLICY_DEFAULTS)
    assert set(drop) == {"rgb"} | (set(READABLE_KEYS) - set(read)) and "depth" in drop and "goal_path" not in drop
    assert set(unused_keys({"use_graph": True, "use_depth": True})) == {"rgb"}
    venv = make_vec_env("DSG/ObjectSearch-Kitchen-v0", 1, 0, "dummy", drop, graph_source="oracle", scene="FloorPlan1",
                        **CHEAP)
    space = venv.observation_space
    # explore_path is read where the task has it (MovedObjectSearch; ObjectSearch's default has none)
    assert not set(drop) & set(space.spaces) and set(read) - {"explore_path", "graph_fresh"} <= set(space.spaces)
    SceneGraphExtractor(space, **POLICY_DEFAULTS)  # builds without the dropped edge arrays
    with pytest.raises(KeyError, match="edge_index"):
        SceneGraphExtractor(space, **{**POLICY_DEFAULTS, "use_graph": True})
    venv.close()


def test_extractor_reads_the_explore_cue_where_the_task_has_it():
    from agents.extractors import SceneGraphExtractor
    from agents.ppo import POLICY_DEFAULTS, make_vec_env, unused_keys

    assert "explore_path" not in unused_keys() and "explore_path" in unused_keys({"use_explore": False})
    venv = make_vec_env("DSG/MovedObjectSearch-Kitchen-v0", 1, 0, "dummy", unused_keys(), graph_source="oracle",
                        scene="FloorPlan1", **CHEAP)
    space = venv.observation_space
    on = SceneGraphExtractor(space, **POLICY_DEFAULTS)
    off = SceneGraphExtractor(space, **{**POLICY_DEFAULTS, "use_explore": False})
    assert on.has_explore and not off.has_explore
    assert on.head[0].in_features == off.head[0].in_features + space["explore_path"].shape[0]
    # and graph_fresh (MovedObjectSearch's fresh_cue)
    assert "graph_fresh" not in unused_keys() and "graph_fresh" in unused_keys({"use_fresh": False})
    no_fresh = SceneGraphExtractor(space, **{**POLICY_DEFAULTS, "use_fresh": False})
    assert on.has_fresh and not no_fresh.has_fresh and on.head[0].in_features == no_fresh.head[0].in_features + 1
    from stable_baselines3.common.preprocessing import preprocess_obs

    obs = preprocess_obs({k: torch.as_tensor(v) for k, v in venv.reset().items()}, space)
    assert on(obs).shape == (1, on.features_dim)
    venv.close()


def test_training_env_kwargs_skip_shading_only_where_nothing_reads_colours():
    from agents.ppo import TRAIN_FAILED_STOP_PENALTY, training_env_kwargs

    kw, drop = training_env_kwargs("DSG/ObjectSearch-Kitchen-v0", "oracle", 40, simulator_settings={"render_cache": 4})
    assert kw["simulator_settings"] == {"frame_rgb": False, "render_cache": 4} and "rgb" in drop
    assert kw["failed_stop_ends"] is False and kw["failed_stop_penalty"] == TRAIN_FAILED_STOP_PENALTY
    assert kw["max_steps"] == kw["max_episode_steps"] == 40
    assert "simulator_settings" not in training_env_kwargs("DSG/ObjectSearch-Kitchen-v0", "dsg")[0]
    assert "simulator_settings" not in training_env_kwargs("DSG/ObjectSearch-Kitchen-v0", "oracle",
                                                           simulator="ai2thor")[0]
    assert training_env_kwargs("DSG/ObjectSearch-Kitchen-v0", "oracle", 40, max_steps=9)[0]["max_steps"] == 9


def _look_at(sim, nav_xy, target, cam_z):
    """The planner's observation (pose, depth) from a camera at ``nav_xy`` looking at ``target``."""
    from dsg_env.geometry import yaw_pitch_pose

    d = np.asarray(target, np.float64) - np.array([nav_xy[0], nav_xy[1], cam_z])
    yaw = float(np.rad2deg(np.arctan2(d[1], d[0])))
    pitch = float(np.rad2deg(np.arctan2(-d[2], np.linalg.norm(d[:2]))))
    T = yaw_pitch_pose([nav_xy[0], nav_xy[1], cam_z], yaw, pitch)
    depth = sim.render_pose(T, want_rgb=False).depth
    pose = np.array([nav_xy[0], nav_xy[1], cam_z, np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw)),
                     np.deg2rad(pitch)], np.float32)
    return {"pose": pose, "depth": np.nan_to_num(depth, nan=0.0, posinf=0.0)[..., None].astype(np.float32)}


def test_planner_depth_check_tells_a_moved_objects_old_place_from_the_object():
    from dsg_env.geometry import AABB

    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", graph_source="oracle", **CHEAP)
    obs, info = env.reset(seed=3)
    u = env.unwrapped
    agent = GraphPlannerAgent(env)
    agent.reset(obs, info)
    cam_z = float(obs["pose"][2])
    objs = {o.object_id: o for o in u.sim.objects()}
    verdicts = {"now": [], "old": []}
    for r in u.relocations:
        if r.inside:
            continue
        now = objs[r.object_id].aabb
        shift = np.asarray(r.old_position) - np.asarray(r.new_position)
        boxes = {"now": now, "old": AABB(now.min + shift, now.max + shift)}
        for kind, box in boxes.items():
            near = np.linalg.norm(u.nav.xy - box.center[:2], axis=1)
            for k in np.nonzero((near > 0.5) & (near < 1.2))[0]:
                verdicts[kind].append(agent._occupied(_look_at(u.sim, u.nav.xy[k], box.center, cam_z), box))
    assert True in verdicts["now"] and False not in verdicts["now"]  # never says "empty" where the object is
    assert verdicts["old"].count(False) > 3 * verdicts["old"].count(True)  # its old place seen empty
