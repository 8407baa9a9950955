"""Parity of the geometric reasoner with the Dyn-THOR ground truth on perfect geometry.

The ground truth (:func:`dsg_env.data.dynthor` via :func:`dsg_env.data.gt_relations.gt_relations`)
and the reasoner share one rule book (:mod:`dsg_env.graph.relation_rules`), so on the simulator's
exact boxes and mesh surface points the reasoner must give every ground-truth edge, with the same
predicate and direction, and no other. What it cannot know from geometry, and so what may differ:

- ``on`` / ``in`` come from the simulator's parent receptacle in the ground truth; the reasoner
  infers them from the object's points (roof, walls, support surface). On exact meshes it agrees
  on every support edge of these rooms.
- Candidate pairs (the paper's proximity filter) drop ground-truth box relations between objects
  more than ``overlap_distance`` apart (``above`` / ``below`` across a gap, ``next to`` a few cm
  away, a low box under a table): no method's Table III row can contain them. Support pairs touch
  and are always candidates.

Measured on the canonical layouts FloorPlan1-4, 201-204, 301-304, 401-404 (the rooms of Dyn-THOR's
test split, stage 1): all 807 ground-truth edges reproduced exactly over all pairs, no other edge.
Through the candidate filter 440 of them remain (lost: 202 ``next to``, 89 ``above``, 76 ``below``).
Seeded layouts can hold furniture the room generator leaves interpenetrating (``generate("bathroom",
1)``: a toilet standing inside a vanity's volume, which the box rule calls ``under`` and the
reasoner, seeing the vanity's body around and under it, ``in``); none of the rooms below does.
"""

from itertools import combinations

import pytest

from dsg_env.data.dynthor.generate import _relations
from dsg_env.graph.relation_rules import RelationRules
from dsg_env.graph.vocab import IN, ON
from dsg_env.relations.objects import objects_from_simulator
from dsg_env.relations.reason import GeometricReasoner, reason_relations
from dsg_env.relations.relation import Relation

sim_mod = pytest.importorskip("dsg_env.sim.builtin.simulator")

#: One room of each kind (kitchen, living room, bedroom, bathroom).
SCENES = ["FloorPlan1", "FloorPlan201", "FloorPlan301", "FloorPlan401"]


def _ground_truth(sim) -> dict[frozenset, tuple[str, str, str]]:
    """The generator's own annotation of the current layout: ``{pair: (subject, predicate, object)}``."""
    rels = _relations({o.object_id: o for o in sim.objects()}, RelationRules())
    return {frozenset((s, o)): (s, p, o) for s, p, o, _rule in rels}


def _load(scene):
    sim = sim_mod.BuiltinSimulator()
    sim.reset(scene)
    return sim, objects_from_simulator(sim)


@pytest.mark.parametrize("scene", SCENES)
def test_reasoner_reproduces_the_ground_truth_on_exact_geometry(scene):
    sim, objs = _load(scene)
    gt = _ground_truth(sim)
    assert len(gt) >= 20
    g = GeometricReasoner()
    rels = [Relation(*d[:3], 1.0, g.name) for a, b in combinations(objs, 2) if (d := g.decide(a, b))]
    pred = {frozenset((r.subject, r.object)): r.triple() for r in g.refine(rels)}
    differ = sorted((sorted(k), gt.get(k), pred.get(k)) for k in gt.keys() | pred.keys() if gt.get(k) != pred.get(k))
    assert not differ, differ
    # every predicate the rooms hold is reproduced somewhere (the parity is not vacuous)
    assert {ON, IN, "next to"} <= {p for _, p, _ in gt.values()}


@pytest.mark.parametrize("scene", ["FloorPlan1", "FloorPlan301"])
def test_candidates_lose_only_box_relations_across_a_gap(scene):
    sim, objs = _load(scene)
    gt = _ground_truth(sim)
    rels, report = reason_relations(objs)
    cand = {frozenset((p.id_i, p.id_j)) for p in report.candidates}
    pred = {frozenset((r.subject, r.object)): r.triple() for r in rels}
    lost = [t for k, t in gt.items() if k not in cand]
    assert lost and all(p not in (ON, IN) for _, p, _ in lost), lost  # support pairs touch
    kept = {k: t for k, t in gt.items() if k in cand}
    assert sum(pred.get(k) == t for k, t in kept.items()) == len(kept), \
        sorted(t for k, t in kept.items() if pred.get(k) != t)
