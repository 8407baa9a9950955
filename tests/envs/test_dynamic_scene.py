"""DynamicSceneEnv: spaces, seeding, relocation, graph sources, events, rendering, wrappers, nav grid."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.error import ClosedEnvironmentError, ResetNeeded

from dsg_env.envs import ACTIONS, DynamicSceneEnv, NavGrid, ground_truth_graph
from dsg_env.envs.wrappers import DropKeys, GymGraphObservation
from dsg_env.geometry import AABB

FAST = {"scene": "FloorPlan1", "width": 64, "height": 64}


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
    return out, env.trajectory


def _same(a, b) -> bool:
    return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in x)


@pytest.mark.parametrize("source", ["oracle", "stale", "none"])
def test_spaces_and_seeded_rollouts(source):
    env = DynamicSceneEnv(graph_source=source, **FAST)
    actions = [0, 1, 0, 2, 4, 0, 0, 3, 1, 0]
    o1, t1 = _rollout(env, 3, actions)
    for o in o1:
        assert env.observation_space.contains(o)
    o2, t2 = _rollout(env, 3, actions)
    assert _same(o1, o2) and t1 == t2
    o3, _ = _rollout(env, 4, actions)
    assert not _same(o1, o3)  # another seed: another start / relocation


def test_relocation_and_graph_sources_agree_with_the_simulator():
    env = DynamicSceneEnv(graph_source="oracle", num_moved=3, **FAST)
    _, info = env.reset(seed=0)
    moved = info["moved_ids"]
    assert len(moved) == 3
    g = info["scene_graph"]
    now = {o.object_id: o for o in env.sim.objects()}
    prior = {o.object_id: o for o in env.prior_objects}
    for oid in moved:
        assert g.node(oid).state == "appeared"
        assert np.allclose(g.node(oid).box.center, now[oid].aabb.center)
        assert not np.allclose(prior[oid].aabb.center, now[oid].aabb.center)
    assert env.graph_accuracy()["f1"] == 1.0
    stale = DynamicSceneEnv(graph_source="stale", num_moved=3, **FAST)
    _, info = stale.reset(seed=0)
    sg = info["scene_graph"]
    for oid in moved:
        assert sg.node(oid).state == "stable"
        assert np.allclose(sg.node(oid).box.center, prior[oid].aabb.center)
    acc = stale.graph_accuracy()
    assert acc["mrr"] == 1.0 and acc["f1"] < 1.0
    empty = DynamicSceneEnv(graph_source="none", **FAST)
    _, info = empty.reset(seed=0)
    assert len(info["scene_graph"]) == 0 and empty.graph_accuracy()["f1"] == 0.0


def test_ground_truth_graph_edges_follow_parents():
    env = DynamicSceneEnv(graph_source="oracle", **FAST)
    env.reset(seed=0)
    g = ground_truth_graph(env.sim)
    objs = [o for o in env.sim.objects() if not o.structural]
    expected = {(o.object_id, "in" if o.inside else "on", p) for o in objs for p in o.parent_receptacles if p in g}
    assert set(g.edges()) == expected and expected


def test_events_and_graph_every():
    env = DynamicSceneEnv(graph_source="oracle", graph_every=3, events=(1,), event_moved=1, **FAST)
    _, info = env.reset(seed=1)
    n0 = len(info["moved_ids"])
    g0 = info["scene_graph"]
    _, _, _, _, info = env.step(1)
    assert len(info["moved_ids"]) == n0 + 1
    new = info["moved_ids"][-1]
    assert info["scene_graph"] is g0  # not updated before step 3
    env.step(1)
    _, _, _, _, info = env.step(1)
    assert info["scene_graph"].node(new).state == "appeared"
    assert not np.allclose(info["scene_graph"].node(new).box.center, g0.node(new).box.center)


def test_observation_equals_a_fresh_encoding_while_the_table_is_kept():
    # the env keeps its encoder table while the source hands back the same graph; every observation
    # must still equal a fresh encoding of the graph the agent sees (also after the event's update)
    env = DynamicSceneEnv(graph_source="oracle", graph_every=2, events=(3,), event_moved=1, **FAST)
    obs, _ = env.reset(seed=2)
    tables = []
    for t in range(8):
        ref = env.encoder.encode(env.scene_graph, env._frame.T_wc, goal=None)
        assert all(np.array_equal(obs[k], ref[k]) for k in ref), t
        tables.append(env._table)
        obs, *_ = env.step(1 + t % 2)
    assert tables[1] is tables[0]  # step 2 re-read the same graph: the table was kept
    assert len({id(x) for x in tables}) == 2  # ... and rebuilt once, after the event's new graph


def test_stop_terminates_and_max_steps_truncates():
    env = DynamicSceneEnv(graph_source="none", max_steps=3, **FAST)
    env.reset(seed=0)
    assert env.step(1)[3] is False
    env.step(1)
    _, _, term, trunc, _ = env.step(1)
    assert (term, trunc) == (False, True)
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step(ACTIONS.index("Stop"))
    assert (term, trunc) == (True, False)


def test_path_length_counts_successful_moves():
    env = DynamicSceneEnv(graph_source="none", **FAST)
    env.reset(seed=0)
    moves = 0
    for _ in range(12):
        _, _, _, _, info = env.step(0)
        moves += int(info["last_action_success"])
    assert info["path_length"] == pytest.approx(0.25 * moves)


def test_render_panel():
    env = DynamicSceneEnv(graph_source="oracle", render_mode="rgb_array", **FAST)
    env.reset(seed=0)
    env.step(0)
    img = env.render()
    assert img.shape == (256, 512, 3) and img.dtype == np.uint8
    assert img[:, 256:].std() > 10  # the map is drawn
    assert DynamicSceneEnv.metadata["render_fps"] > 0


def test_dsg_source_smoke():
    # one walkthrough viewpoint (4 frames) and one agent update keep this cheap
    env = DynamicSceneEnv(graph_source="dsg-single", graph_every=4, walkthrough_spacing=50.0, num_moved=2,
                          dsg={"map_width": 64, "map_height": 48}, **FAST)
    obs, info = env.reset(seed=0)
    assert len(env.walkthrough_poses()) == 4
    assert len(info["scene_graph"]) > 0  # the walkthrough mapped something
    assert env.source.dsg.stage == 1  # begin_stage() after the walkthrough
    for _ in range(4):
        obs, *_ = env.step(1)
    assert len(env.source.dsg.reports) == 4 + 1 + 1  # walkthrough, start frame, step 4
    assert env.observation_space.contains(obs)
    acc = env.graph_accuracy()
    assert 0.0 <= acc["f1"] <= 1.0


def test_dsg_source_maps_on_its_own_thread_count(monkeypatch):
    # the walkthrough and every update run on DSGSourceConfig.threads (default 1); the caller's pools come back
    from dsg_env.pipeline import DSG
    from dsg_env.splat.threads import set_threads, thread_counts

    seen = []
    real = DSG.update

    def spy(self, *a, **k):
        seen.append(thread_counts())
        return real(self, *a, **k)

    monkeypatch.setattr(DSG, "update", spy)
    before = thread_counts()
    set_threads(2)
    two = thread_counts()
    try:
        env = DynamicSceneEnv(graph_source="dsg-single", graph_every=2, walkthrough_spacing=50.0, num_moved=2,
                              dsg={"map_width": 64, "map_height": 48}, cache_dir=None, **FAST)
        env.reset(seed=0)
        env.step(1)
        env.step(1)
        assert len(seen) == 4 + 1 + 1  # walkthrough, start frame, step 2
        assert set(seen) == {(1, 1, 1)}
        assert thread_counts() == two
        env.close()
        env = DynamicSceneEnv(graph_source="dsg-single", graph_every=2, walkthrough_spacing=50.0, num_moved=2,
                              dsg={"map_width": 64, "map_height": 48, "threads": None}, cache_dir=None, **FAST)
        seen.clear()
        env.reset(seed=0)
        assert seen and set(seen) == {two}
        env.close()
    finally:
        import numba
        import torch
        from threadpoolctl import threadpool_limits

        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])
        threadpool_limits(limits=before[2], user_api="blas")
    with pytest.raises(ValueError, match="threads must be None or an int >= 1"):
        DynamicSceneEnv(graph_source="dsg", dsg={"threads": 0}, **FAST)


def test_wrappers():
    env = GymGraphObservation(DropKeys(DynamicSceneEnv(graph_source="oracle", **FAST), ("rgb",)))
    obs, _ = env.reset(seed=0)
    assert "rgb" not in obs and "node_feats" not in obs
    assert isinstance(env.observation_space["graph"], spaces.Graph)
    assert env.observation_space.contains(obs)
    assert obs["graph"].nodes.shape[0] == len(env.unwrapped.scene_graph)
    with pytest.raises(KeyError, match="nope"):
        DropKeys(DynamicSceneEnv(graph_source="none", **FAST), ("nope",))


def test_bad_options_are_named():
    with pytest.raises(TypeError, match="grpah_source"):
        DynamicSceneEnv(grpah_source="oracle")
    with pytest.raises(ValueError, match="FloorPlan999"):
        DynamicSceneEnv(scene="FloorPlan999")
    with pytest.raises(ValueError, match="graph_source"):
        DynamicSceneEnv(graph_source="magic")
    with pytest.raises(ValueError, match="graph_every"):
        DynamicSceneEnv(graph_every=0)
    env = DynamicSceneEnv(graph_source="none", **FAST)
    with pytest.raises(ResetNeeded, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(17)


def test_episode_contract_reset_needed_bool_action_and_close():
    env = DynamicSceneEnv(graph_source="none", max_steps=3, **FAST)
    env.reset(seed=0)
    for bad in (True, False, np.bool_(True), np.array(True), 1.0, "0", None):
        with pytest.raises(ValueError, match="action must be an int"):
            env.step(bad)
    assert env.step(np.int64(1))[0] is not None  # numpy integers are fine
    # after termination (Stop) the next step needs a reset; terminated does not flip back
    *_, term, trunc, _ = env.step(5)
    assert term and not trunc
    with pytest.raises(ResetNeeded, match="episode is over"):
        env.step(0)
    # after truncation too
    env.reset(seed=1)
    outs = [env.step(1) for _ in range(3)]
    assert [o[3] for o in outs] == [False, False, True]
    with pytest.raises(ResetNeeded):
        env.step(1)
    env.reset(seed=1)
    env.step(1)  # a reset starts a new episode
    env.close()
    env.close()  # closing twice is allowed
    with pytest.raises(ClosedEnvironmentError):
        env.step(0)
    with pytest.raises(ClosedEnvironmentError):
        env.reset(seed=0)


def test_nav_grid_paths():
    # a 5x5 grid with a wall in the middle column except the top row
    pts = [((j + 1) * 0.25, (i + 1) * 0.25) for i in range(5) for j in range(5) if not (j == 2 and i < 4)]
    nav = NavGrid(np.array(pts), 0.25)
    s, g = nav.nearest((0.25, 0.25)), nav.nearest((1.25, 0.25))
    path = nav.astar(s, [g])
    assert path[0] == s and path[-1] == g
    assert len(path) - 1 == 12  # up 4, across 4, down 4
    assert nav.distances_to([g], diagonal=False)[s] == pytest.approx(12 * 0.25)
    assert nav.distances_to([g], diagonal=True)[s] < 12 * 0.25
    assert nav.astar(s, [g], blocked={(path[k], path[k + 1]) for k in range(len(path) - 1)}) is None
    near = nav.nodes_near_boxes([AABB(np.array([1.2, 0.2, 0]), np.array([1.3, 0.3, 1]))], 0.26)
    assert g in near.tolist()
    with pytest.raises(ValueError, match="grid"):
        NavGrid(np.array([[0.1, 0.3]]), 0.25)
