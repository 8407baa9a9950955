"""GraphEncoder: fixed-size arrays, egocentric / camera / world geometry, named columns, goal flag,
truncation, spaces, gymnasium Graph."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from dsg_env.geometry import AABB, yaw_pitch_pose
from dsg_env.graph import EncoderConfig, GraphEncoder, SceneGraph, to_gym_graph, vocab

CATS = ["Mug", "DiningTable", "Apple"]


def scene() -> SceneGraph:
    g = SceneGraph()
    g.add_node("b_table", "DiningTable", box=AABB([1.5, -0.5, 0.0], [2.5, 0.5, 0.8]), n_obs=9)
    g.add_node("a_mug", "Mug", state="appeared", box=AABB([1.9, -0.1, 0.8], [2.1, 0.3, 0.9]), n_obs=0)
    g.add_node("c_sofa", "Sofa", state="missing", centroid=[-4.0, 0.0, 0.4], n_obs=100)
    g.add_edge("a_mug", "on", "b_table", confidence=0.9)
    g.add_edge("c_sofa", "next to", "b_table", confidence=0.2)
    return g


CAMERA = EncoderConfig(frame="camera")


def test_encode_layout_and_values():
    enc = GraphEncoder(CATS, max_nodes=5, max_edges=4, config=CAMERA)
    assert enc.feature_dim == len(CATS) + 1 + 11
    T = yaw_pitch_pose([0.0, 0.0, 1.0], yaw_deg=0.0)  # at the origin, looking along +x
    obs = enc.encode(scene(), T)
    space = enc.observation_space()
    assert space.contains(obs)
    assert obs["node_feats"].shape == (5, 15) and obs["node_feats"].dtype == np.float32
    np.testing.assert_array_equal(obs["node_mask"], [1, 1, 1, 0, 0])
    f = obs["node_feats"]
    # slot order by id: a_mug, b_table, c_sofa
    np.testing.assert_array_equal(f[0, :4], [1, 0, 0, 0])
    np.testing.assert_array_equal(f[2, :4], [0, 0, 0, 1])  # Sofa is not a category -> unknown
    # camera axes: x right (= world -y), y down (= world -z), z forward (= world +x)
    np.testing.assert_allclose(f[0, enc.slices["position"]], [-0.1, 0.15, 2.0], atol=1e-6)
    np.testing.assert_array_equal(f[:3, enc.slices["goal"]], 0.0)  # no goal given
    np.testing.assert_allclose(f[0, enc.slices["extent"]], [0.4, 0.1, 0.2], atol=1e-6)
    np.testing.assert_allclose(f[2, enc.slices["extent"]], 0.0)  # no box
    np.testing.assert_array_equal(f[:3, enc.slices["state"]], [[0, 1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(f[:3, enc.slices["count"]].ravel(), np.log1p([0, 9, 100]), rtol=1e-6)
    np.testing.assert_array_equal(obs["edge_mask"], [1, 1, 0, 0])
    np.testing.assert_array_equal(obs["edge_index"][:2], [[0, 1], [2, 1]])
    assert [vocab.PREDICATES[i] for i in obs["edge_type"][:2]] == ["on", "next to"]
    np.testing.assert_array_equal(obs["edge_index"][2:], 0)


def test_deterministic_and_pose_dependent():
    enc = GraphEncoder(CATS, 8, 8, config=CAMERA)
    T = yaw_pitch_pose([0.5, 0.2, 1.2], 30.0, 20.0)
    a, b = enc.encode(scene(), T), enc.encode(scene().copy(), T)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c = enc.encode(scene(), yaw_pitch_pose([0.5, 0.2, 1.2], 120.0, 20.0))
    assert not np.allclose(a["node_feats"], c["node_feats"])
    # rotating the agent does not change the distance to a node
    s = enc.slices["position"]
    np.testing.assert_allclose(np.linalg.norm(a["node_feats"][:3, s], axis=1),
                               np.linalg.norm(c["node_feats"][:3, s], axis=1), rtol=1e-5)


def test_truncation_keeps_nearest_and_edges_between_kept():
    g = SceneGraph()
    for i in range(10):
        g.add_node(f"n{i}", "Mug", centroid=[float(i), 0.0, 0.0])
    for i in range(9):
        g.add_edge(f"n{i}", "next to", f"n{i + 1}", confidence=i / 10)
    enc = GraphEncoder(CATS, max_nodes=4, max_edges=2)
    T = np.eye(4)
    T[:3, 3] = [9.0, 0.0, 0.0]  # nearest are n9, n8, n7, n6
    assert enc.slot_ids(g, T) == ["n6", "n7", "n8"] + ["n9"]
    obs = enc.encode(g, T)
    assert obs["node_mask"].sum() == 4
    # kept edges among n6..n9: n6-n7 (0.6), n7-n8 (0.7), n8-n9 (0.8); MAX_E=2 keeps the 2 most confident
    np.testing.assert_array_equal(obs["edge_index"], [[1, 2], [2, 3]])
    np.testing.assert_array_equal(obs["edge_mask"], [1, 1])


def test_empty_graph_and_bad_input():
    enc = GraphEncoder(CATS, 3, 3)
    obs = enc.encode(SceneGraph(), np.eye(4))
    assert enc.observation_space().contains(obs) and obs["node_mask"].sum() == 0
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="agent pose T_wc is not a rigid transform"):
        enc.encode(scene(), bad)
    with pytest.raises(ValueError, match="duplicates"):
        GraphEncoder(["Mug", "Mug"], 3, 3)
    with pytest.raises(ValueError, match="positive"):
        GraphEncoder(CATS, 0, 3)


def test_embedding_fn_and_far_nodes_are_clipped():
    def embed(label: str) -> np.ndarray:
        return np.array([len(label), -len(label)], np.float32)

    enc = GraphEncoder(None, 4, 4, embed_fn=embed, embed_dim=2)
    g = scene()
    g.add_node("z_far", "Mug", centroid=[500.0, 0.0, 0.0])
    obs = enc.encode(g, np.eye(4))
    assert enc.observation_space().contains(obs)
    np.testing.assert_array_equal(obs["node_feats"][0, :2], [3, -3])
    assert obs["node_feats"][3, enc.slices["position"]][0] == enc.config.max_range  # egocentric distance
    with pytest.raises(ValueError, match="returned shape"):
        GraphEncoder(None, 4, 4, embed_fn=lambda s: np.zeros(3), embed_dim=2).encode(g, np.eye(4))


def test_to_gym_graph_matches_encode():
    enc = GraphEncoder(CATS, 5, 5)
    T = yaw_pitch_pose([0, 0, 1], 10.0)
    gi = to_gym_graph(scene(), enc, T)
    obs = enc.encode(scene(), T)
    assert isinstance(enc.gym_graph_space(), spaces.Graph)
    assert enc.gym_graph_space().contains(gi)
    np.testing.assert_array_equal(gi.nodes, obs["node_feats"][:3])
    np.testing.assert_array_equal(gi.edge_links, obs["edge_index"][:2])
    np.testing.assert_array_equal(gi.edges, obs["edge_type"][:2])


def test_feature_names_match_the_blocks():
    for frame, n_pos in (("egocentric", 4), ("camera", 3), ("world", 3)):
        enc = GraphEncoder(CATS, 4, 4, config=EncoderConfig(frame=frame))
        names = enc.feature_names
        assert len(names) == enc.feature_dim == enc.observation_space()["node_feats"].shape[1]
        assert len(set(names)) == len(names)
        assert names[enc.slices["category"]] == tuple(f"category={c}" for c in CATS) + ("category=unknown",)
        assert names[enc.slices["goal"]] == ("goal",)
        assert len(names[enc.slices["position"]]) == n_pos and len(names[enc.slices["extent"]]) == 3
        assert names[enc.slices["state"]] == ("state=stable", "state=appeared", "state=missing")
        assert names[-1] == "log_count"
        spans = sorted((s.start, s.stop) for s in enc.slices.values())
        assert spans[0][0] == 0 and spans[-1][1] == enc.feature_dim
        assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))  # blocks tile the columns
    with pytest.raises(ValueError, match="frame"):
        GraphEncoder(CATS, 4, 4, config=EncoderConfig(frame="polar"))


def test_egocentric_distance_bearing_height_and_goal_flag():
    enc = GraphEncoder(CATS, 5, 4)
    assert enc.config.frame == "egocentric"
    col = {n: i for i, n in enumerate(enc.feature_names)}
    T = yaw_pitch_pose([0.0, 0.0, 1.0], yaw_deg=90.0, pitch_deg=30.0)  # heading +y, looking down
    f = enc.encode(scene(), T, goal="Mug")["node_feats"]
    # a_mug centre (2.0, 0.1, 0.85): 2 m along +x, which is to the right of a +y heading
    mug = f[0]
    assert mug[col["distance"]] == pytest.approx(np.hypot(2.0, 0.1), rel=1e-6)
    bearing = np.arctan2(mug[col["bearing_sin"]], mug[col["bearing_cos"]])
    assert bearing == pytest.approx(np.arctan2(-2.0, 0.1), abs=1e-6)
    assert mug[col["height"]] == pytest.approx(0.85 - 1.0, abs=1e-6)
    # extent in the heading frame: the mug box is 0.2 (x) by 0.4 (y) by 0.1 (z); forward is +y
    np.testing.assert_allclose(mug[enc.slices["extent"]], [0.4, 0.2, 0.1], atol=1e-6)
    # the goal flag marks exactly the goal category's nodes (a_mug), not the table or the sofa
    np.testing.assert_array_equal(f[:3, col["goal"]], [1.0, 0.0, 0.0])
    # the pitch does not change the egocentric columns, the heading does
    g = enc.encode(scene(), yaw_pitch_pose([0.0, 0.0, 1.0], 90.0, 0.0), goal="Mug")["node_feats"]
    np.testing.assert_allclose(g[:3], f[:3], atol=1e-6)
    h = enc.encode(scene(), yaw_pitch_pose([0.0, 0.0, 1.0], 0.0, 0.0), goal="Mug")["node_feats"]
    assert h[0, col["bearing_cos"]] == pytest.approx(2.0 / np.hypot(2.0, 0.1), rel=1e-6)
    assert enc.observation_space().contains(enc.encode(scene(), T, goal="Mug"))


def test_world_frame_is_pose_independent():
    enc = GraphEncoder(CATS, 5, 4, config=EncoderConfig(frame="world"))
    a = enc.encode(scene(), yaw_pitch_pose([0.0, 0.0, 1.0], 0.0))["node_feats"]
    b = enc.encode(scene(), yaw_pitch_pose([1.0, 2.0, 1.0], 120.0, 30.0))["node_feats"]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[0, enc.slices["position"]], [2.0, 0.1, 0.85], atol=1e-6)


def test_table_reuse_matches_a_fresh_encode():
    enc = GraphEncoder(CATS, 2, 1)  # truncation and edge limit active
    g = scene()
    table = enc.tabulate(g)
    for T in (yaw_pitch_pose([0, 0, 1], 0.0), yaw_pitch_pose([-3.0, 0.5, 1.2], 200.0, 30.0)):
        a, b = enc.encode(g, T, goal="Mug"), enc.encode(g, T, goal="Mug", table=table)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize("max_edges", [1, 4])
def test_the_tables_prebuilt_edges_equal_the_computed_ones(max_edges):
    from dataclasses import replace

    enc = GraphEncoder(CATS, max_nodes=5, max_edges=max_edges, config=CAMERA)
    table = enc.tabulate(scene())
    assert table.all_slot_edges is not None
    rows = np.arange(len(table.ids))
    np.testing.assert_array_equal(enc._edges(table, rows), enc._edges(replace(table, all_slot_edges=None), rows))
    assert GraphEncoder(CATS, max_nodes=2, max_edges=4).tabulate(scene()).all_slot_edges is None  # truncated
