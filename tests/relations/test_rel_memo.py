"""RelationMemo: a call with the memo returns what a call without it returns; only changed objects are redone."""

import pytest

from dsg_env.relations.describe import RuleDescriber
from dsg_env.relations.memo import RelationMemo, object_key
from dsg_env.relations.objects import RelationObject, objects_from_simulator
from dsg_env.relations.reason import reason_relations

sim_mod = pytest.importorskip("dsg_env.sim.builtin.simulator")


@pytest.fixture(scope="module")
def room():
    sim = sim_mod.BuiltinSimulator()
    frame = sim.reset("FloorPlan1", seed=0)
    return objects_from_simulator(sim, frames=[frame])


def _triples(rels):
    return [(r.subject, r.predicate, r.object, r.confidence, r.source) for r in rels]


def _moved(o: RelationObject, dx: float) -> RelationObject:
    return RelationObject.from_points(o.object_id, o.label, o.points + [dx, 0.0, 0.0], o.view)


def test_memo_returns_the_uncached_relations_and_redoes_only_changed_objects(room):
    fresh, rep0 = reason_relations(room, describer=RuleDescriber())
    assert rep0.n_relations > 10
    memo = RelationMemo()
    first, rep1 = reason_relations(room, describer=RuleDescriber(), memo=memo)
    assert _triples(first) == _triples(fresh) and rep1.n_candidates == rep0.n_candidates
    computed = memo.misses
    assert computed > 0 and memo.hits == 0
    again, _ = reason_relations(room, describer=RuleDescriber(), memo=memo)
    assert _triples(again) == _triples(fresh)
    assert memo.misses == computed and memo.hits == computed  # nothing was computed twice

    # one object of a candidate pair moves: only its tests, its description and its pairs are redone
    pair = rep0.candidates[0]
    k = pair.i
    changed = list(room)
    changed[k] = _moved(room[k], 0.03)
    want, rep2 = reason_relations(changed, describer=RuleDescriber())
    before = memo.misses
    got, _ = reason_relations(changed, describer=RuleDescriber(), memo=memo)
    assert _triples(got) == _triples(want)
    redone = memo.misses - before
    involving = sum(1 for p in rep2.candidates if k in (p.i, p.j))
    assert 0 < redone < computed
    assert redone >= involving + 1  # its pairs' relations and its description at least


def test_memo_keeps_only_what_the_latest_call_used(room):
    memo = RelationMemo()
    reason_relations(room, describer=RuleDescriber(), memo=memo)
    full = len(memo)
    reason_relations(room[: len(room) // 2], describer=RuleDescriber(), memo=memo)
    assert 0 < len(memo) < full


def test_object_key_follows_every_input(room):
    o = next(x for x in room if x.view is not None)
    k = object_key(o)
    assert object_key(RelationObject(o.object_id, o.label, o.points.copy(), o.box, o.view)) == k
    assert object_key(_moved(o, 1e-6)) != k
    assert object_key(RelationObject(o.object_id, "Other", o.points, o.box, o.view)) != k
    assert object_key(RelationObject(o.object_id, o.label, o.points, o.box, None)) != k
    rgb = o.view.rgb.copy()
    rgb[0, 0] ^= 1
    view = type(o.view)(rgb, o.view.mask, o.view.labels_image, o.view.labels_by_id, o.view.instance_id,
                        o.view.frame_index)
    assert object_key(RelationObject(o.object_id, o.label, o.points, o.box, view)) != k
