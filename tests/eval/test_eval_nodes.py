"""Node metrics on hand-made scenes with known answers."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from dsg_env.eval.config import EvalConfig
from dsg_env.eval.nodes import (
    GTObject,
    NodeMetrics,
    PredObject,
    aggregate_nodes,
    clean_points,
    default_label_similarity,
    evaluate_nodes,
    exact_label_similarity,
    hungarian_match,
    normalize_label,
)
from dsg_env.geometry import AABB, box_iou_3d


def grid_points(box: AABB, step: float = 0.03) -> np.ndarray:
    """Points on a regular grid over the surface of ``box`` (corners included), like a map's object."""
    axes = [np.linspace(lo, hi, max(2, int(round((hi - lo) / step)) + 1)) for lo, hi in zip(box.min, box.max)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return g[np.any((g == box.min) | (g == box.max), axis=1)]


def box(lo, hi) -> AABB:
    return AABB(np.asarray(lo, float), np.asarray(hi, float))


# A small kitchen: two stable objects, one relocated mug (old box missing, new box appeared) and a
# relocated bowl that moved only 4 cm, so its old and new boxes overlap with IoU >= 0.3.
TABLE = box([0, 0, 0], [1.0, 0.6, 0.7])
FRIDGE = box([2, 0, 0], [2.6, 0.6, 1.6])
MUG_OLD = box([0.1, 0.1, 0.7], [0.2, 0.2, 0.8])
MUG_NEW = box([2.1, 0.1, 1.6], [2.2, 0.2, 1.7])
BOWL_OLD = box([0.5, 0.2, 0.7], [0.7, 0.4, 0.78])
BOWL_NEW = box([0.54, 0.2, 0.7], [0.74, 0.4, 0.78])
GT = [
    GTObject("DiningTable|1", "DiningTable", TABLE, "stable"),
    GTObject("Fridge|1", "Fridge", FRIDGE, "stable"),
    GTObject("Mug|old", "Mug", MUG_OLD, "missing"),
    GTObject("Mug|new", "Mug", MUG_NEW, "appeared"),
    GTObject("Bowl|old", "Bowl", BOWL_OLD, "missing"),
    GTObject("Bowl|new", "Bowl", BOWL_NEW, "appeared"),
]


def perfect_map() -> list[PredObject]:
    return [
        PredObject(0, "dining table", grid_points(TABLE)),
        PredObject(1, "fridge", grid_points(FRIDGE)),
        PredObject(2, "mug", grid_points(MUG_NEW)),
        PredObject(3, "bowl", grid_points(BOWL_NEW)),
    ]


def test_bowl_case_really_overlaps():
    assert box_iou_3d(BOWL_OLD, BOWL_NEW) >= 0.3


def test_perfect_map_scores_one_and_no_residual():
    m = evaluate_nodes(perfect_map(), GT, label_sim=exact_label_similarity)
    assert (m.tp, m.n_pred, m.n_gt, m.n_missing) == (4, 4, 4, 2)
    assert m.precision == m.recall == m.f1 == 1.0
    assert m.n_residual == 0 and m.mrr == 0.0
    assert m.pred_to_gt == {0: "DiningTable|1", 1: "Fridge|1", 2: "Mug|new", 3: "Bowl|new"}
    assert all(x.iou > 0.9 for x in m.matches)


def test_map_keeping_every_missing_object_scores_mrr_100():
    ghosts = [PredObject(10, "Mug", grid_points(MUG_OLD)), PredObject(11, "Bowl", grid_points(BOWL_OLD))]
    m = evaluate_nodes(perfect_map() + ghosts, GT, label_sim=exact_label_similarity)
    assert m.n_residual == 2 and m.mrr == 1.0
    assert {r.pred_id for r in m.residuals} == {10, 11}
    assert m.recall == 1.0 and m.precision == pytest.approx(4 / 6)


def test_static_map_without_update_keeps_ghosts_and_misses_appeared():
    """ConceptGraphs-like: stage-1 objects never removed. The stale bowl still overlaps the new box
    and is credited as the (slightly moved) bowl, so it is not residual; the mug is."""
    stale = [PredObject(0, "dining table", grid_points(TABLE)), PredObject(1, "fridge", grid_points(FRIDGE)),
             PredObject(2, "mug", grid_points(MUG_OLD)), PredObject(3, "bowl", grid_points(BOWL_OLD))]
    m = evaluate_nodes(stale, GT, label_sim=exact_label_similarity)
    assert m.tp == 3 and m.n_residual == 1 and m.mrr == 0.5
    assert m.residuals[0].gt_id == "Mug|old"


def test_swapped_label_fails_threshold_exact():
    preds = perfect_map()
    preds[2] = PredObject(2, "Sofa", preds[2].points)
    m = evaluate_nodes(preds, GT, label_sim=exact_label_similarity)
    assert m.tp == 3 and "Mug|new" not in m.pred_to_gt.values()
    assert any(r.pred_id == 2 and r.gt_id == "Mug|new" and r.label_sim == 0.0 for r in m.rejected)


def test_swapped_label_fails_threshold_with_text_embedding():
    pytest.importorskip("dsg_env.perception.text")
    pytest.importorskip("sentence_transformers")
    a = box([0, 0, 0], [0.1, 0.1, 0.1])
    gt = [GTObject("Apple|1", "Apple", a), GTObject("Sofa|1", "Sofa", box([1, 0, 0], [3, 1, 1]))]
    right = [PredObject("p0", "apple", box=a), PredObject("p1", "sofa", box=box([1, 0, 0], [3, 1, 1]))]
    swapped = [PredObject("p0", "Sofa", box=a), PredObject("p1", "Apple", box=box([1, 0, 0], [3, 1, 1]))]
    good = evaluate_nodes(right, gt)  # default: text-embedding cosine
    bad = evaluate_nodes(swapped, gt)
    assert good.tp == 2 and all(x.label_sim >= 0.75 for x in good.matches)
    assert bad.tp == 0 and all(x.label_sim < 0.75 for x in bad.rejected) and len(bad.rejected) == 2


def test_default_label_similarity_explains_missing_module(monkeypatch):
    monkeypatch.setitem(sys.modules, "dsg_env.perception.text", None)
    with pytest.raises(ImportError, match="exact_label_similarity"):
        default_label_similarity(["a"], ["b"])


def greedy_match(iou: np.ndarray, thr: float) -> list[tuple[int, int]]:
    """Highest-IoU-first greedy assignment: the baseline Hungarian must beat."""
    pairs, used_r, used_c = [], set(), set()
    for flat in np.argsort(-iou, axis=None):
        i, j = np.unravel_index(flat, iou.shape)
        if i in used_r or j in used_c:
            continue
        used_r.add(i)
        used_c.add(j)
        if iou[i, j] >= thr:
            pairs.append((int(i), int(j)))
    return pairs


def test_hungarian_beats_greedy():
    # 1D intervals (unit cross-section): p0 overlaps both GT boxes, p1 only g0.
    g0, g1 = box([0, 0, 0], [1, 1, 1]), box([0.6, 0, 0], [1.6, 1, 1])
    p0, p1 = box([0.25, 0, 0], [1.25, 1, 1]), box([-0.3, 0, 0], [0.7, 1, 1])
    gt = [GTObject("g0", "Mug", g0), GTObject("g1", "Mug", g1)]
    preds = [PredObject("p0", "Mug", box=p0), PredObject("p1", "Mug", box=p1)]
    iou = np.array([[box_iou_3d(p, g) for g in (g0, g1)] for p in (p0, p1)])
    assert iou[0, 0] == iou.max()  # the greedy trap: the best single pair blocks the rest
    assert len(greedy_match(iou, 0.3)) == 1
    m = evaluate_nodes(preds, gt, label_sim=exact_label_similarity)
    assert m.tp == 2 and m.pred_to_gt == {"p0": "g1", "p1": "g0"}


def test_hungarian_match_thresholds_and_shapes():
    iou = np.array([[0.3, 0.0], [0.0, 0.29]])
    sim = np.array([[0.75, 1.0], [1.0, 1.0]])
    kept, rej = hungarian_match(iou, sim, 0.3, 0.75)
    assert kept == [(0, 0)] and rej == [(1, 1)]
    assert hungarian_match(np.zeros((0, 3)), np.zeros((0, 3)), 0.3, 0.75) == ([], [])
    with pytest.raises(ValueError, match="same"):
        hungarian_match(np.zeros((2, 3)), np.zeros((3, 2)), 0.3, 0.75)


def test_dbscan_removes_far_outlier_cluster_and_box_shrinks():
    rng = np.random.default_rng(0)
    body = grid_points(box([0, 0, 0], [0.3, 0.2, 0.2]))
    far = np.array([3.0, 2.0, 1.0]) + rng.uniform(0, 0.05, size=(40, 3))  # a real but smaller cluster
    lone = np.array([[1.5, -1.0, 0.5], [-2.0, 0.0, 0.0]])  # isolated noise points
    pts = np.concatenate([body, far, lone])
    out = clean_points(pts)
    assert np.allclose(out.min(axis=0), [0, 0, 0], atol=1e-9)
    assert np.allclose(out.max(axis=0), [0.3, 0.2, 0.2], atol=1e-9)
    # the same through evaluation: uncleaned the box covers the outliers and the match fails
    gt = [GTObject("Box|1", "Box", box([0, 0, 0], [0.3, 0.2, 0.2]))]
    cleaned = evaluate_nodes([PredObject(0, "Box", pts)], gt, label_sim=exact_label_similarity)
    raw = evaluate_nodes([PredObject(0, "Box", pts)], gt, EvalConfig(clean=False), exact_label_similarity)
    assert cleaned.tp == 1 and cleaned.matches[0].iou == pytest.approx(1.0)
    assert raw.tp == 0 and raw.rejected[0].iou < 0.01


def test_voxel_downsampling_merges_points_in_a_voxel():
    base = grid_points(box([0, 0, 0], [0.2, 0.2, 0.2]), step=0.02)
    dup = np.concatenate([base, base + 1e-4])  # each point twice, in the same 1 cm voxel
    out = clean_points(dup)
    assert len(out) == len(base)


def test_all_noise_policy():
    sparse = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    kept = clean_points(sparse, EvalConfig(all_noise="keep"))
    assert len(kept) == 4
    assert clean_points(sparse, EvalConfig(all_noise="drop")).shape == (0, 3)
    gt = [GTObject("A|1", "A", box([0, 0, 0], [1, 1, 1]))]
    m = evaluate_nodes([PredObject(0, "A", sparse)], gt, EvalConfig(all_noise="drop"), exact_label_similarity)
    assert m.n_dropped == 1 and m.n_pred == 0 and m.precision == 0.0 and m.recall == 0.0
    m = evaluate_nodes([PredObject(0, "A", sparse)], gt, EvalConfig(all_noise="keep"), exact_label_similarity)
    assert m.tp == 1


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        clean_points(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        clean_points(np.array([[0, 0, np.nan]]))
    with pytest.raises(ValueError, match="predicted object 7"):
        evaluate_nodes([PredObject(7, "A", np.full((3, 3), np.inf))], GT, label_sim=exact_label_similarity)
    with pytest.raises(ValueError, match="duplicate predicted id 0"):
        evaluate_nodes([PredObject(0, "A", box=TABLE), PredObject(0, "B", box=TABLE)], GT,
                       label_sim=exact_label_similarity)
    with pytest.raises(ValueError, match="state 'moved'"):
        GTObject("x", "X", TABLE, "moved")
    with pytest.raises(ValueError, match="neither points nor a box"):
        PredObject(1, "X")
    with pytest.raises(ValueError, match="label_sim returned shape"):
        evaluate_nodes(perfect_map(), GT, label_sim=lambda a, b: np.zeros((1, 1)))
    with pytest.raises(ValueError, match="dbscan_eps"):
        EvalConfig(dbscan_eps=0)
    with pytest.raises(ValueError, match="label_sim_threshold"):
        EvalConfig(label_sim_threshold=1.5)


def test_labels_normalise():
    assert normalize_label("CoffeeMachine") == normalize_label("coffee_machine") == "coffee machine"
    assert normalize_label("CoffeeMachine|+1.00|+0.90|-0.50") == "coffee machine"
    s = exact_label_similarity(["Mug", "Cup"], ["mug"])
    assert s.tolist() == [[1.0], [0.0]]


def test_empty_cases():
    m = evaluate_nodes([], GT, label_sim=exact_label_similarity)
    assert (m.precision, m.recall, m.f1, m.mrr) == (0.0, 0.0, 0.0, 0.0)
    m = evaluate_nodes([], [], label_sim=exact_label_similarity)
    assert all(math.isnan(v) for v in (m.precision, m.recall, m.f1, m.mrr))


def test_aggregate_macro_vs_micro():
    a = NodeMetrics(tp=1, n_pred=1, n_gt=4, n_missing=2, n_residual=1)  # P 1, R .25, F1 .4, MRR .5
    b = NodeMetrics(tp=3, n_pred=6, n_gt=3, n_missing=0, n_residual=0)  # P .5, R 1, F1 2/3, MRR nan
    mac = aggregate_nodes([a, b])
    assert mac["precision"] == pytest.approx(0.75)
    assert mac["recall"] == pytest.approx(0.625)
    assert mac["f1"] == pytest.approx((0.4 + 2 / 3) / 2)
    assert mac["mrr"] == pytest.approx(0.5)  # the scene without missing objects is skipped
    mic = aggregate_nodes([a.to_dict(), b.to_dict()], mode="micro")  # dicts, as read from a cache
    assert mic["precision"] == pytest.approx(4 / 7) and mic["recall"] == pytest.approx(4 / 7)
    assert mic["f1"] == pytest.approx(8 / 14) and mic["mrr"] == pytest.approx(0.5)
    assert mic["tp"] == 4 and mic["n_scenes"] == 2 and mic["aggregation"] == "micro"
    with pytest.raises(ValueError, match="macro"):
        aggregate_nodes([a], mode="mean")


def test_config_round_trip():
    c = EvalConfig()
    assert (c.voxel_size, c.dbscan_eps, c.dbscan_min_points, c.iou_threshold, c.label_sim_threshold) == (
        0.01, 0.1, 10, 0.3, 0.75)
    assert EvalConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ValueError, match="unknown EvalConfig keys"):
        EvalConfig.from_dict({"eps": 1})


def test_graph_adapters():
    from dsg_env.eval.nodes import gt_objects_from_graph, pred_objects_from_graph
    from dsg_env.graph import SceneGraph

    gt = SceneGraph("gt")
    for o in GT:
        gt.add_node(o.id, label=o.label, state=o.state, box=o.box)
    pred = SceneGraph("pred")
    for o in perfect_map():
        pred.add_node(f"n{o.id}", label=o.label, state="stable", box=TABLE)  # boxes replaced by points below
    pred.add_node("ghost", label="Mug", state="missing", box=MUG_OLD)  # declared gone by the method
    gts = gt_objects_from_graph(gt)
    assert sorted(g.id for g in gts) == sorted(o.id for o in GT)
    pts = {f"n{o.id}": o.points for o in perfect_map()}
    preds = pred_objects_from_graph(pred, pts)
    assert len(preds) == 4
    m = evaluate_nodes(preds, gts, label_sim=exact_label_similarity)
    assert m.f1 == 1.0 and m.mrr == 0.0
    with_ghost = evaluate_nodes(pred_objects_from_graph(pred, pts, include_missing=True), gts,
                                label_sim=exact_label_similarity)
    assert with_ghost.n_residual == 1
    only_boxes = pred_objects_from_graph(pred)  # every node falls back to its (wrong) table box
    assert evaluate_nodes(only_boxes, gts, label_sim=exact_label_similarity).tp == 1


@pytest.mark.parametrize("seed", range(12))
def test_grid_dbscan_equals_open3d(seed):
    """The numba grid DBSCAN gives open3d's clusters: identical on core points; a border point may
    differ only when it lies within eps of two clusters (open3d: first come, grid: nearest core)."""
    import open3d as o3d

    from dsg_env.eval.cleaning import dbscan_grid

    rng = np.random.default_rng(seed)
    parts = [rng.normal(rng.uniform(-2, 2, 3), rng.uniform(0.02, 0.3), (int(rng.integers(5, 300)), 3))
             for _ in range(int(rng.integers(1, 6)))]
    pts = np.concatenate(parts + [rng.uniform(-3, 3, (int(rng.integers(0, 40)), 3))])
    eps, mp = float(rng.choice([0.05, 0.1, 0.2])), int(rng.integers(2, 15))
    ref = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)).cluster_dbscan(eps, mp))
    got = dbscan_grid(pts, eps, mp)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    core = (d < eps).sum(axis=1) >= mp
    assert np.array_equal(ref[core], got[core])
    assert np.array_equal(ref == -1, got == -1)
    for i in np.nonzero(ref != got)[0]:
        assert not core[i]
        near = {int(x) for x in ref[(d[i] < eps) & core]}
        assert len(near) >= 2 and int(got[i]) in near


def test_grid_backend_in_clean_points():
    rng = np.random.default_rng(3)
    body = grid_points(box([0, 0, 0], [0.4, 0.3, 0.2]), step=0.01)
    pts = np.concatenate([body, np.array([2.0, 0, 0]) + rng.uniform(0, 0.05, (30, 3))])
    a = clean_points(pts)
    b = clean_points(pts, EvalConfig(dbscan_backend="grid"))
    assert np.array_equal(a, b) and len(a) == len(body)
    with pytest.raises(ValueError, match="dbscan_backend"):
        EvalConfig(dbscan_backend="sklearn")
