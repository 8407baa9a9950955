"""The rule book of box predicates (dsg_env.graph.relation_rules) on constructed boxes."""

import numpy as np
import pytest

from dsg_env.geometry import AABB
from dsg_env.graph.relation_rules import RelationRules, box_relation, subject_first, support_predicate


def _box(lo, hi) -> AABB:
    return AABB(np.asarray(lo, float), np.asarray(hi, float))


TABLE = _box([0, 0, 0], [1.0, 1.0, 0.75])


def test_under_needs_the_floor_level_the_footprint_and_headroom():
    crate = _box([0.3, 0.3, 0.0], [0.6, 0.6, 0.3])
    r = box_relation(crate, TABLE)
    assert r.predicate == "under" and r.strength == pytest.approx(1.0)
    assert box_relation(_box([0.3, 0.3, 0.1], [0.6, 0.6, 0.4]), TABLE) is None  # not on the floor
    assert box_relation(_box([0.3, 0.3, 0.0], [0.6, 0.6, 0.73]), TABLE) is None  # top within support_gap
    half_out = _box([0.85, 0.3, 0.0], [1.15, 0.6, 0.3])  # half its footprint outside the table's
    assert box_relation(half_out, TABLE) is None


def test_above_below_need_a_gap_and_overlapping_footprints():
    lamp = _box([0.1, 0.1, 1.3], [0.25, 0.25, 1.5])
    assert box_relation(lamp, TABLE).predicate == "above"
    assert box_relation(_box([0.1, 0.1, 0.76], [0.25, 0.25, 0.9]), TABLE) is None  # touching: support, not a box rule
    assert box_relation(_box([0.1, 0.1, 1.8], [0.25, 0.25, 1.9]), TABLE) is None  # beyond max_vertical_gap
    shelf = _box([0.0, 0.0, 1.0], [1.0, 1.0, 1.02])
    hanging = _box([0.4, 0.4, 0.5], [0.5, 0.5, 0.9])
    r = box_relation(hanging, shelf)
    assert r.predicate == "below" and r.strength == pytest.approx(1.0)
    # the footprint threshold is over the smaller footprint: 25 % overlap is too little
    corner = _box([0.95, 0.95, 1.3], [1.05, 1.05, 1.4])
    assert box_relation(corner, TABLE) is None
    assert box_relation(corner, TABLE, RelationRules(min_footprint_overlap=0.2)).predicate == "above"


def test_next_to_needs_the_same_level_a_small_gap_and_no_stacking():
    chair = _box([1.05, 0.2, 0.0], [1.5, 0.7, 0.9])
    r = box_relation(chair, TABLE)
    assert r.predicate == "next to" and r.strength == pytest.approx(1.0 - 0.05 / 0.15)
    assert box_relation(_box([1.2, 0.2, 0.0], [1.5, 0.7, 0.9]), TABLE) is None  # 20 cm > max_side_gap
    assert box_relation(_box([1.05, 0.2, 0.06], [1.5, 0.7, 0.9]), TABLE) is None  # bottoms 6 cm apart


def test_subject_and_support():
    small, big = _box([0, 0, 0], [0.1, 0.1, 0.1]), TABLE
    assert subject_first(small, "z", big, "a") and not subject_first(big, "a", small, "z")
    assert subject_first(small, "a", small, "b") and not subject_first(small, "b", small, "a")  # ties: the id
    assert support_predicate(True) == "in" and support_predicate(False) == "on"
    assert set(RelationRules().to_dict()) == {
        "support_gap", "max_vertical_gap", "min_footprint_overlap", "min_under_footprint", "floor_tol",
        "level_tol", "min_level_overlap", "max_side_gap", "max_side_footprint_overlap"}
