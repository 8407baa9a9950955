"""Edge metrics on a small constructed graph with known PE / Evaluable / CM / FM."""

from __future__ import annotations

import math

import pytest

from dsg_env.eval.config import EvalConfig
from dsg_env.eval.edges import EdgeMetrics, aggregate_edges, canonical_triples, evaluate_edges
from dsg_env.eval.nodes import GTObject, PredObject, evaluate_nodes, exact_label_similarity
from dsg_env.geometry import AABB

MATCH = {"p1": "g1", "p2": "g2", "p3": "g3"}  # p4 is unmatched
GT = [("g1", "on", "g2"), ("g3", "next to", "g2"), ("g1", "above", "g3"), ("g2", "on", "g4")]
PRED = [
    ("p1", "on", "p2"),       # fine
    ("p2", "on", "p1"),       # coarse only: the pair is related, the direction is wrong
    ("p2", "next to", "p3"),  # fine: symmetric, GT has it the other way round
    ("p1", "in", "p3"),       # coarse only: g1-g3 related (above), wrong predicate
    ("p4", "on", "p1"),       # not evaluable: p4 unmatched
    ("p3", "below", "p1"),    # fine with inverse matching (g1 above g3), coarse without
    ("p2", "under", "p3"),    # coarse only
    ("p1", "next to", "p1x"),  # not evaluable
]


def test_known_counts():
    m = evaluate_edges(PRED, GT, MATCH)
    assert (m.pe, m.evaluable, m.coarse, m.fine, m.n_gt) == (8, 6, 6, 3, 4)
    assert m.coarse_rate == pytest.approx(1.0) and m.fine_rate == pytest.approx(0.5)
    outcome = {(s, p, o): r for s, p, o, r in m.outcomes}
    assert outcome[("p1", "on", "p2")] == "fine"
    assert outcome[("p2", "on", "p1")] == "coarse"
    assert outcome[("p4", "on", "p1")] == "unmatched"


def test_inverse_predicates_can_be_turned_off():
    m = evaluate_edges(PRED, GT, MATCH, EvalConfig(match_inverse_predicates=False))
    assert (m.coarse, m.fine) == (6, 2)


def test_unrelated_pair_is_evaluable_but_not_coarse():
    m = evaluate_edges([("p1", "on", "p2")], [("g2", "on", "g3")], MATCH)
    assert (m.pe, m.evaluable, m.coarse, m.fine) == (1, 1, 0, 0)
    assert m.outcomes[0][3] == "evaluable"


def test_symmetric_duplicates_and_none_collapse():
    t = canonical_triples([("a", "next to", "b"), ("b", "Next_To", "a"), ("a", "none", "c"), ("a", "on", "b")])
    assert len(t) == 2 and ("a", "on", "b") in t
    m = evaluate_edges([("p2", "next to", "p3"), ("p3", "next to", "p2")], GT, MATCH)
    assert (m.pe, m.fine) == (1, 1)


def test_bad_relations_are_named():
    with pytest.raises(ValueError, match="unknown predicate 'beside'"):
        evaluate_edges([("p1", "beside", "p2")], GT, MATCH)
    with pytest.raises(ValueError, match="itself"):
        evaluate_edges([("p1", "on", "p1")], GT, MATCH)
    with pytest.raises(ValueError, match="not a"):
        evaluate_edges([("p1", "on")], GT, MATCH)
    with pytest.raises(ValueError, match="one-to-one"):
        evaluate_edges(PRED, GT, {"p1": "g1", "p2": "g1"})


def test_matching_from_node_metrics():
    """End to end: the node matching decides which edges are evaluable."""
    b = [AABB([i, 0, 0], [i + 0.5, 0.5, 0.5]) for i in range(3)]
    gts = [GTObject(f"g{i}", "Box", b[i]) for i in range(3)]
    preds = [PredObject("a", "Box", box=b[0]), PredObject("b", "Box", box=b[1]),
             PredObject("c", "Chair", box=b[2])]  # c fails the label check: not matched
    nodes = evaluate_nodes(preds, gts, label_sim=exact_label_similarity)
    m = evaluate_edges([("a", "next to", "b"), ("b", "next to", "c")], [("g0", "next to", "g1")], nodes)
    assert (m.pe, m.evaluable, m.coarse, m.fine) == (2, 1, 1, 1)


def test_aggregate_is_per_scene_mean_and_rate_of_means():
    scenes = [EdgeMetrics(pe=16, evaluable=5, coarse=2, fine=1), EdgeMetrics(pe=15, evaluable=3, coarse=1, fine=0),
              {"pe": 15, "evaluable": 5, "coarse": 2, "fine": 1}]
    a = aggregate_edges(scenes)
    assert a["n_scenes"] == 3
    assert (a["pe"], a["evaluable"], a["coarse"], a["fine"]) == pytest.approx((46 / 3, 13 / 3, 5 / 3, 2 / 3))
    assert a["coarse_rate"] == pytest.approx(5 / 13) and a["total_coarse"] == 5
    assert math.isnan(EdgeMetrics(pe=1, evaluable=0, coarse=0, fine=0).coarse_rate)
    with pytest.raises(ValueError, match="lacks"):
        aggregate_edges([{"pe": 1}])
