"""The geometric reasoner on the built-in simulator's rooms, against their ground-truth support relations."""

import pytest

from dsg_env.graph.vocab import PREDICATES
from dsg_env.relations.describe import RuleDescriber
from dsg_env.relations.objects import objects_from_simulator
from dsg_env.relations.reason import reason_relations

sim_mod = pytest.importorskip("dsg_env.sim.builtin.simulator")


def ground_truth(sim, ids):
    """``(child, on|in, receptacle)`` from the simulator's parent receptacles (the floor excluded)."""
    return {(o.object_id, "in" if o.inside else "on", p)
            for o in sim.objects() if not o.structural for p in o.parent_receptacles if p in ids}


@pytest.mark.parametrize("scene", ["FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401"])
def test_support_relations_of_builtin_rooms(scene):
    sim = sim_mod.BuiltinSimulator()
    sim.reset(scene, seed=0)
    objs = objects_from_simulator(sim)
    ids = {o.object_id for o in objs}
    gt = ground_truth(sim, ids)
    assert len(gt) >= 15
    rels, report = reason_relations(objs)
    pred = {r.triple() for r in rels}
    pairs = {frozenset((s, o)) for s, _, o in pred}
    coarse = sum(frozenset((s, o)) in pairs for s, _, o in gt)
    fine = len(gt & pred)
    # Measured on seeds 0-2 of 16 rooms: 1069 of 1072 ground-truth relations found with the right
    # predicate and direction; the misses are objects the simulator leaves floating 3 cm above a bed.
    assert coarse >= 0.9 * len(gt) and fine >= 0.9 * len(gt), (scene, len(gt), coarse, fine, sorted(gt - pred))
    assert {r.predicate for r in rels} <= set(PREDICATES)
    assert report.n_candidates >= coarse


def test_views_and_rule_descriptions_from_a_rendered_frame():
    sim = sim_mod.BuiltinSimulator()
    frame = sim.reset("FloorPlan1", seed=0)
    objs = objects_from_simulator(sim, frames=[frame])
    seen = [o for o in objs if o.view is not None]
    assert seen, "the first frame shows some object"
    for o in seen:
        assert o.view.frame_index == frame.index and o.view.mask.sum() == (frame.instance == o.view.instance_id).sum()
    descs = RuleDescriber().describe_all(seen)
    labels = {o.object_type for o in sim.objects()}  # structural surfaces are context too
    neigh = [n for d in descs.values() for n in d.neighbours]
    assert neigh and all(n.label in labels for n in neigh)
    assert all(d.describer == "rule" and d.colours for d in descs.values())
    rels, report = reason_relations(objs, describer=RuleDescriber())
    assert report.describer == "rule" and report.n_relations > 0
