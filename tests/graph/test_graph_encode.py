"""GraphEncoder: fixed-size arrays, agent-frame geometry, truncation, spaces, gymnasium Graph."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from dsg_env.geometry import AABB, yaw_pitch_pose
from dsg_env.graph import GraphEncoder, SceneGraph, to_gym_graph, vocab

CATS = ["Mug", "DiningTable", "Apple"]


def scene() -> SceneGraph:
    g = SceneGraph()
    g.add_node("b_table", "DiningTable", box=AABB([1.5, -0.5, 0.0], [2.5, 0.5, 0.8]), n_obs=9)
    g.add_node("a_mug", "Mug", state="appeared", box=AABB([1.9, -0.1, 0.8], [2.1, 0.3, 0.9]), n_obs=0)
    g.add_node("c_sofa", "Sofa", state="missing", centroid=[-4.0, 0.0, 0.4], n_obs=100)
    g.add_edge("a_mug", "on", "b_table", confidence=0.9)
    g.add_edge("c_sofa", "next to", "b_table", confidence=0.2)
    return g


def test_encode_layout_and_values():
    enc = GraphEncoder(CATS, max_nodes=5, max_edges=4)
    assert enc.feature_dim == len(CATS) + 1 + 10
    T = yaw_pitch_pose([0.0, 0.0, 1.0], yaw_deg=0.0)  # at the origin, looking along +x
    obs = enc.encode(scene(), T)
    space = enc.observation_space()
    assert space.contains(obs)
    assert obs["node_feats"].shape == (5, 14) and obs["node_feats"].dtype == np.float32
    np.testing.assert_array_equal(obs["node_mask"], [1, 1, 1, 0, 0])
    f = obs["node_feats"]
    # slot order by id: a_mug, b_table, c_sofa
    np.testing.assert_array_equal(f[0, :4], [1, 0, 0, 0])
    np.testing.assert_array_equal(f[2, :4], [0, 0, 0, 1])  # Sofa is not a category -> unknown
    # camera axes: x right (= world -y), y down (= world -z), z forward (= world +x)
    np.testing.assert_allclose(f[0, enc.slices["center"]], [-0.1, 0.15, 2.0], atol=1e-6)
    np.testing.assert_allclose(f[0, enc.slices["extent"]], [0.4, 0.1, 0.2], atol=1e-6)
    np.testing.assert_allclose(f[2, enc.slices["extent"]], 0.0)  # no box
    np.testing.assert_array_equal(f[:3, enc.slices["state"]], [[0, 1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(f[:3, enc.slices["count"]].ravel(), np.log1p([0, 9, 100]), rtol=1e-6)
    np.testing.assert_array_equal(obs["edge_mask"], [1, 1, 0, 0])
    np.testing.assert_array_equal(obs["edge_index"][:2], [[0, 1], [2, 1]])
    assert [vocab.PREDICATES[i] for i in obs["edge_type"][:2]] == ["on", "next to"]
    np.testing.assert_array_equal(obs["edge_index"][2:], 0)


def test_deterministic_and_pose_dependent():
    enc = GraphEncoder(CATS, 8, 8)
    T = yaw_pitch_pose([0.5, 0.2, 1.2], 30.0, 20.0)
    a, b = enc.encode(scene(), T), enc.encode(scene().copy(), T)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c = enc.encode(scene(), yaw_pitch_pose([0.5, 0.2, 1.2], 120.0, 20.0))
    assert not np.allclose(a["node_feats"], c["node_feats"])
    # rotating the agent does not change the distance to a node
    s = enc.slices["center"]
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
    assert obs["node_feats"][3, enc.slices["center"]].max() == enc.config.max_range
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
