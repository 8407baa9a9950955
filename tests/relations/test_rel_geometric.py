import numpy as np
import pytest
from relations_helpers import IDS

from dsg_env.graph.vocab import PREDICATES
from dsg_env.relations.describe import Neighbour, ObjectDescription
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.reason import GeometricConfig, GeometricReasoner, reason_relations
from dsg_env.relations.synthetic import box_surface_points, random_scene, table_points


def _obj(oid, center, size, n=400, seed=0):
    return RelationObject.from_points(oid, oid.split("|")[0], box_surface_points(center, size, n, seed))


def _triples(rels):
    return {(r.subject.split("|")[0], r.predicate, r.object.split("|")[0]) for r in rels}


def test_tabletop_scene(tabletop):
    rels, report = reason_relations(list(tabletop.values()))
    assert _triples(rels) == {
        ("Mug", "on", "DiningTable"),
        ("Bowl", "on", "DiningTable"),
        ("Apple", "in", "Bowl"),
        ("Book", "on", "DiningTable"),
        ("DeskLamp", "on", "DiningTable"),
        ("Book", "next to", "DeskLamp"),
    }
    assert report.reasoner == "geometric" and report.describer is None
    assert report.n_candidates == 7 and report.n_relations == 6
    assert report.predicates == {"on": 4, "in": 1, "next to": 1}
    assert set(report.timings) == {"candidates", "describe", "reason", "total"}
    assert all(r.source == "geometric" and 0.5 <= r.confidence <= 1.0 for r in rels)


def test_indirect_support_is_pruned_only_when_asked(tabletop):
    objs = [tabletop[k] for k in ("table", "bowl", "apple")]
    rels, _ = reason_relations(objs, GeometricReasoner(GeometricConfig(prune_indirect_support=False)))
    assert ("Apple", "on", "DiningTable") in _triples(rels)
    rels, _ = reason_relations(objs)
    assert _triples(rels) == {("Bowl", "on", "DiningTable"), ("Apple", "in", "Bowl")}


def test_box_under_a_table():
    table = RelationObject.from_points(IDS["table"], "DiningTable", table_points((0, 0), (1.2, 0.8, 0.75), 3000, 1))
    low = _obj("Box|low", (0.0, 0.0, 0.15), (0.3, 0.3, 0.3))
    g = GeometricReasoner()
    assert g.decide(low, table)[:3] == ("Box|low", "under", IDS["table"])
    # Through the candidate stage the box must come within d of the table's points: a tall box
    # whose top is 3 cm below the underside of the 4 cm top slab.
    tall = _obj("Box|tall", (0.0, 0.0, 0.34), (0.3, 0.3, 0.68))
    rels, report = reason_relations([table, tall])
    assert report.n_candidates == 1
    assert _triples(rels) == {("Box", "under", "DiningTable")}
    # A low box is not a candidate: its points are nowhere near the table's (the paper's rule).
    assert reason_relations([table, low])[1].n_candidates == 0


def test_contained_without_roof_is_in_and_with_roof_on_the_floor_is_under():
    # The same small box inside a big box's volume: a table-like roof above -> under, else in.
    table = RelationObject.from_points("T|1", "SideTable", table_points((0, 0), (0.6, 0.6, 0.6), 2000, 2))
    box = _obj("Box|1", (0, 0, 0.1), (0.2, 0.2, 0.2))
    assert GeometricReasoner().decide(box, table)[1] == "under"
    crate = RelationObject.from_points("Crate|1", "Crate", box_surface_points(
        (0, 0, 0.3), (0.6, 0.6, 0.6), 2000, 3, faces=("-x", "+x", "-y", "+y", "-z")))
    assert GeometricReasoner().decide(box, crate)[1] == "in"


def test_shelf_above_counter():
    counter = _obj("CounterTop|1", (0.0, 0.0, 0.45), (1.2, 0.6, 0.9), 1500, 1)
    shelf = _obj("Shelf|1", (0.0, 0.1, 1.5), (1.0, 0.3, 0.03), 500, 2)
    g = GeometricReasoner()
    assert g.decide(shelf, counter)[:3] == ("Shelf|1", "above", "CounterTop|1")
    assert g.decide(counter, shelf)[:3] == ("Shelf|1", "above", "CounterTop|1")  # order-independent
    # The smaller object is the subject: a small box below a big shelf unit reads "below".
    unit = _obj("ShelvingUnit|1", (0.0, 0.0, 1.6), (1.0, 0.4, 0.6), 800, 3)
    box = _obj("Box|2", (0.0, 0.0, 0.95), (0.3, 0.3, 0.1), 300, 4)
    assert g.decide(box, counter)[1] == "on"
    assert g.decide(box, unit)[:3] == ("Box|2", "below", "ShelvingUnit|1")
    # A shelf 4 cm above the counter is close enough to be a candidate, and is "above" (not touching).
    low_shelf = _obj("Shelf|2", (0.0, 0.1, 0.9 + 0.04 + 0.015), (1.0, 0.3, 0.03), 500, 5)
    rels, report = reason_relations([counter, low_shelf])
    assert report.n_candidates == 1 and _triples(rels) == {("Shelf", "above", "CounterTop")}


def test_next_to_needs_the_same_level_and_no_stacking():
    g = GeometricReasoner()
    book = _obj("Book|1", (0, 0, 0.015), (0.2, 0.15, 0.03))
    lamp = _obj("Lamp|1", (0.205, 0, 0.2), (0.15, 0.15, 0.4))
    assert g.decide(lamp, book)[:3] == ("Book|1", "next to", "Lamp|1")
    raised = _obj("Lamp|2", (0.205, 0, 0.3 + 0.2), (0.15, 0.15, 0.4))  # 30 cm higher: not the same level
    assert g.decide(book, raised) is None
    far = _obj("Lamp|3", (0.5, 0, 0.2), (0.15, 0.15, 0.4))  # 32.5 cm gap > max_side_gap
    assert g.decide(book, far) is None


def test_mug_hovering_is_not_on():
    table = _obj("Table|1", (0, 0, 0.375), (1.0, 1.0, 0.75), 1000)
    g = GeometricReasoner()
    assert g.decide(_obj("Mug|1", (0, 0, 0.80), (0.08, 0.08, 0.1)), table)[1] == "on"
    assert g.decide(_obj("Mug|2", (0, 0, 0.80 + 0.1), (0.08, 0.08, 0.1)), table)[1] == "above"
    # Over the table's edge with only 25 % of its footprint supported.
    assert g.decide(_obj("Mug|3", (0.52, 0.0, 0.80), (0.08, 0.08, 0.1)), table) is None


def test_context_evidence_raises_confidence_only(tabletop):
    g = GeometricReasoner()
    mug, table = tabletop["mug"], tabletop["table"]
    base = g.reason(None, mug, table)

    def desc(direction):
        return ObjectDescription(mug.object_id, "Mug", "", "", "Mug", "", "rule",
                                 neighbours=[Neighbour(table.object_id, "DiningTable", direction, 0.3)])

    up = g.reason(None, mug, table, desc("below"))
    wrong = g.reason(None, mug, table, desc("above"))
    assert up.triple() == base.triple() == wrong.triple()
    assert up.confidence == pytest.approx(min(1.0, base.confidence + 0.1))
    assert wrong.confidence == base.confidence


def test_random_scenes_are_deterministic_and_use_the_vocabulary():
    objs = random_scene(40, 300, seed=11)
    r1, rep1 = reason_relations(objs)
    r2, rep2 = reason_relations(random_scene(40, 300, seed=11))
    assert [r.triple() for r in r1] == [r.triple() for r in r2]
    assert rep1.n_candidates == rep2.n_candidates > 0
    assert {r.predicate for r in r1} <= set(PREDICATES)
    assert len({frozenset((r.subject, r.object)) for r in r1}) == len(r1)  # one relation per pair


def test_duplicate_ids_are_rejected(tabletop):
    with pytest.raises(ValueError, match="duplicate object ids"):
        reason_relations([tabletop["mug"], tabletop["mug"]])


def test_relation_object_validation():
    with pytest.raises(ValueError, match=r"points must be \[N, 3\]"):
        RelationObject.from_points("a", "Mug", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        RelationObject.from_points("a", "Mug", np.full((4, 3), np.nan))
