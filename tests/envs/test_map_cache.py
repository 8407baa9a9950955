"""The walkthrough map cache: a warm reset is the cold one, keys follow the inputs, broken entries rebuild."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from dsg_env.envs import DynamicSceneEnv
from dsg_env.envs.map_cache import MapCache, Walkthrough, default_cache_dir
from dsg_env.geometry import TELEPORTED

# one walkthrough viewpoint (4 frames) at 64x64 keeps a cold reset to a few seconds
SMALL = {"scene": "FloorPlan1", "width": 64, "height": 64, "graph_source": "dsg", "walkthrough_spacing": 50.0,
         "num_moved": 2, "graph_every": 2}
ACTIONS = [1, 0, 2, 0, 1, 0]


def _episode(env, seed, actions=ACTIONS):
    obs, info = env.reset(seed=seed)
    out = [(obs, info["scene_graph"])]
    for a in actions:
        obs, _, _, _, info = env.step(a)
        out.append((obs, info["scene_graph"]))
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for (oa, ga), (ob, gb) in zip(a, b):
        assert sorted(oa) == sorted(ob)
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k], err_msg=k)
        assert ga == gb


def _entries(root):
    return sorted(p.name for p in root.iterdir() if not p.name.startswith("."))


def test_warm_reset_is_the_cold_reset(tmp_path):
    env = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    cold = _episode(env, 3)
    assert env.source.cache_status == "miss" and len(_entries(tmp_path)) == 1
    cold_graph = env.walkthrough_graph
    warm = _episode(env, 3)
    assert env.source.cache_status == "hit"
    _assert_same(cold, warm)  # observations, graph arrays and SceneGraphs of every step
    assert env.walkthrough_graph == cold_graph
    # a fresh env (another process would do the same) reads the entry too
    other = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    _assert_same(cold, _episode(other, 3))
    assert other.source.cache_status == "hit"
    # and the episode is the one an env without a cache plays
    off = DynamicSceneEnv(cache_dir=None, **SMALL)
    _assert_same(cold, _episode(off, 3))
    assert off.source.cache_status == "off" and len(off.source.dsg.reports) == 4 + 1 + 3


def test_the_key_follows_the_config_and_the_layout(tmp_path):
    env = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    env.reset(seed=0)
    env.reset(seed=1)  # another agent start, the same layout: the same walkthrough, the same entry
    assert env.source.cache_status == "hit" and len(_entries(tmp_path)) == 1
    other = DynamicSceneEnv(cache_dir=str(tmp_path), dsg={"map_width": 40, "map_height": 30}, **SMALL)
    other.reset(seed=0)
    assert other.source.cache_status == "miss" and len(_entries(tmp_path)) == 2
    layout = DynamicSceneEnv(cache_dir=str(tmp_path), random_layout=True, **SMALL)
    layout.reset(seed=0)
    assert layout.source.cache_status == "miss" and len(_entries(tmp_path)) == 3


# one kind of damage in the default suite (13 s each on 2 cores); the other two behind -m slow
@pytest.mark.parametrize("damage", [pytest.param("graph", marks=pytest.mark.slow),
                                    pytest.param("archive", marks=pytest.mark.slow), "missing"])
def test_a_broken_entry_is_rebuilt(tmp_path, caplog, damage):
    env = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    cold = _episode(env, 5, ACTIONS[:2])  # one graph update after the reset
    (key,) = _entries(tmp_path)
    e = tmp_path / key
    if damage == "graph":
        (e / "graph.json").write_text("{not json")
    elif damage == "archive":
        p = e / "map" / "gaussians.npz"
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    else:
        (e / "map" / "map.json").unlink()
    with caplog.at_level(logging.WARNING, logger="dsg_env.envs.map_cache"):
        again = _episode(env, 5, ACTIONS[:2])
    assert env.source.cache_status == "miss"
    assert any("rebuilding" in r.getMessage() for r in caplog.records)
    _assert_same(cold, again)
    assert key in MapCache(tmp_path)
    env.reset(seed=5)
    assert env.source.cache_status == "hit"


def test_cache_dir_default_and_off(tmp_path, monkeypatch):
    monkeypatch.setenv("DSG_CACHE_DIR", str(tmp_path / "c"))
    assert DynamicSceneEnv(**SMALL).config.cache_dir == str(tmp_path / "c")
    monkeypatch.setenv("DSG_CACHE_DIR", "")
    env = DynamicSceneEnv(**SMALL)
    env.reset(seed=0)
    assert env.source.cache_status == "off"
    monkeypatch.delenv("DSG_CACHE_DIR")
    assert default_cache_dir().endswith("maps") and "dsg-env" in default_cache_dir()


def test_a_warm_reset_renders_no_walkthrough_frame(tmp_path, monkeypatch):
    env = DynamicSceneEnv(cache_dir=str(tmp_path), **SMALL)
    calls = []
    real = env.sim.render_pose
    monkeypatch.setattr(env.sim, "render_pose", lambda T, *a, **k: calls.append(1) or real(T, *a, **k))
    env.reset(seed=0)
    cold, calls[:] = len(calls), []
    env.reset(seed=0)
    assert env.source.cache_status == "hit" and cold - len(calls) == len(env.walkthrough_poses()) == 4
    oracle = DynamicSceneEnv(cache_dir=str(tmp_path), **{**SMALL, "graph_source": "oracle"})
    oracle.reset(seed=0)
    assert len(_entries(tmp_path)) == 1  # sources without a map keep nothing there
    w = Walkthrough(env.sim, env.walkthrough_poses())
    assert all(w[i].meta[TELEPORTED] and w[i].index == i for i in range(len(w)))


def test_layouts_are_the_ones_resets_draw():
    env = DynamicSceneEnv(scene="kitchen", graph_source="oracle", width=32, height=32)
    assert env.layouts(3) == [("FloorPlan1", None), ("FloorPlan2", None), ("FloorPlan3", None)]
    assert len(env.layouts()) == 30
    rnd = DynamicSceneEnv(scene="kitchen", random_layout=True, graph_source="oracle", width=32, height=32)
    drawn = rnd.layouts(3)
    for seed, (scene, layout) in zip(range(3), drawn):
        rnd.reset(seed=seed)
        assert (rnd.scene_name, rnd.sim.seed) == (scene, layout)
    with pytest.raises(ValueError, match="how many"):
        rnd.layouts()


@pytest.mark.slow
def test_a_default_reset_rejects_no_walkthrough_pose(caplog):
    """The walkthrough teleports: the map's pose-jump guard must not reject its frames (issue 16)."""
    probe = DynamicSceneEnv(scene="FloorPlan8", cache_dir=None)
    probe._load_layout("FloorPlan8", None)
    P = np.array([T[:3, 3] for T in probe.walkthrough_poses()])
    longest = float(np.linalg.norm(np.diff(P, axis=0), axis=1).max())
    # the tour's longest jump depends on the machine (4.5 m on an AMD EPYC; over the default 6 m guard on the one
    # this was written on): a guard at half of it makes the tour jump further than the guard allows anywhere
    env = DynamicSceneEnv(scene="FloorPlan8", cache_dir=None,  # defaults otherwise
                          dsg={"dsg": {"map": {"max_pose_jump": longest / 2}}})
    assert env.source._new().config.map.max_pose_jump == longest / 2 < longest
    with caplog.at_level(logging.WARNING):
        env.reset(seed=0)
    assert not [r.getMessage() for r in caplog.records if "pose rejected" in r.getMessage()]
    assert all(r.skipped is None for r in env.source.dsg.reports)
