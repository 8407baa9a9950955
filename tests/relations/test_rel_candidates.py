import numpy as np
import pytest
from relations_helpers import IDS
from scipy.spatial import cKDTree

from dsg_env.relations.candidates import CandidateConfig, candidate_pairs, overlap_ratio
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.synthetic import box_surface_points, random_scene


def _names(pairs):
    return {frozenset((p.id_i.split("|")[0], p.id_j.split("|")[0])) for p in pairs}


def test_tabletop_candidates_are_the_touching_pairs(tabletop):
    pairs = candidate_pairs(list(tabletop.values()))
    expected = {frozenset(p) for p in [("DiningTable", "Mug"), ("DiningTable", "Bowl"), ("DiningTable", "Apple"),
                                      ("DiningTable", "Book"), ("DiningTable", "DeskLamp"), ("Bowl", "Apple"),
                                      ("Book", "DeskLamp")]}
    assert _names(pairs) == expected
    for p in pairs:
        assert p.i < p.j and p.iou > 0 and 0.05 <= p.overlap <= 1.0
        assert p.smaller in (p.i, p.j)


def test_far_apart_objects_give_no_pair(tabletop):
    objs = [tabletop["fridge"], tabletop["table"], tabletop["mug"]]
    assert not any(IDS["fridge"] in (p.id_i, p.id_j) for p in candidate_pairs(objs))
    # Two mugs 10 cm apart: boxes grown by d/2 = 2.5 cm do not meet.
    a = RelationObject.from_points("a", "Mug", box_surface_points((0, 0, 0), (0.1, 0.1, 0.1), 300, 1))
    b = RelationObject.from_points("b", "Mug", box_surface_points((0.2, 0, 0), (0.1, 0.1, 0.1), 300, 2))
    assert candidate_pairs([a, b]) == []


def test_mug_on_table_needs_the_margin(tabletop):
    objs = [tabletop["table"], tabletop["mug"]]
    # The mug's bottom face and the table's top share the plane z = 0.75: zero-volume intersection.
    assert candidate_pairs(objs, CandidateConfig(box_margin=0.0)) == []
    (pair,) = candidate_pairs(objs)
    assert pair.smaller == 1 and pair.overlap > 0.3


def test_iou_positive_but_points_far_is_dropped():
    # A small box inside a big hollow box (only its surface is sampled), far from every wall.
    big = RelationObject.from_points("big", "Cabinet", box_surface_points((0, 0, 0), (2, 2, 2), 2000, 0))
    small = RelationObject.from_points("small", "Ball", box_surface_points((0, 0, 0), (0.1, 0.1, 0.1), 200, 1))
    assert candidate_pairs([big, small]) == []
    # Moving it against a wall makes it a candidate.
    wall = RelationObject.from_points("wall", "Ball", box_surface_points((0, 0, -0.94), (0.1, 0.1, 0.1), 200, 1))
    assert len(candidate_pairs([big, wall])) == 1


def test_overlap_ratio_matches_a_kdtree():
    rng = np.random.default_rng(3)
    a, b = rng.random((400, 3)), rng.random((300, 3)) + [0.5, 0, 0]
    for d in (0.02, 0.05, 0.1):
        ref = np.mean(cKDTree(b).query(a)[0] <= d)
        assert overlap_ratio(a, b, d) == pytest.approx(ref, abs=1e-3)
    assert overlap_ratio(np.zeros((0, 3)), b, 0.1) == 0.0


def test_min_overlap_threshold_drops_grazing_pairs(tabletop):
    objs = [tabletop["table"], tabletop["lamp"]]  # overlap ~0.16 (bottom face and lowest 5 cm of the sides)
    assert len(candidate_pairs(objs)) == 1
    assert candidate_pairs(objs, CandidateConfig(min_overlap=0.5)) == []


def test_subsampling_is_seeded_and_deterministic():
    objs = random_scene(20, 800, seed=4)
    cfg = CandidateConfig(max_points=100, seed=7)
    assert candidate_pairs(objs, cfg) == candidate_pairs(objs, cfg)
    full = {(p.i, p.j) for p in candidate_pairs(objs)}
    sub = {(p.i, p.j) for p in candidate_pairs(objs, cfg)}
    assert len(full ^ sub) <= max(2, len(full) // 5)  # a subset of 100 points changes few decisions


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="overlap_distance"):
        CandidateConfig(overlap_distance=0.0)
    with pytest.raises(ValueError, match="min_overlap"):
        CandidateConfig(min_overlap=1.5)
    with pytest.raises(ValueError, match="box_margin"):
        CandidateConfig(box_margin=-0.1)


def test_faiss_thread_setting_is_restored(tabletop):
    import faiss

    before = faiss.omp_get_max_threads()
    candidate_pairs(list(tabletop.values()), CandidateConfig(faiss_threads=1))
    assert faiss.omp_get_max_threads() == before
