"""Ground-truth spatial relations of Dyn-THOR from the simulator's support graph and the GT boxes.

Two sources, applied per stage to the objects present in that stage (structural surfaces --
floor, walls, ceiling -- are not scene-graph nodes and take part in no relation):

1. **Support** (from the simulator, exact): an object whose parent receptacle is a non-structural
   object gets ``(object, "in", parent)`` when it rests inside the parent (a shelf compartment, a
   cabinet, a basin: ``SimObject.inside``), else ``(object, "on", parent)``. Objects resting on the
   floor get no support edge (the floor is not a node).
2. **Geometric** (from the GT axis-aligned boxes): for every ordered pair without a support edge
   between them, the box predicates of the rule book :mod:`dsg_env.graph.relation_rules`
   (``under``, ``above`` / ``below``, ``next to``; thresholds in its :class:`RelationRules`), the
   smaller object (box volume) as the subject; one edge per pair (the evaluation matches an inverse
   pair, ``a above b`` == ``b below a``; ``next to`` is symmetric).

The geometric rules are box-only and shared with the geometric reasoner, so on perfect boxes it
recovers every geometric GT edge; their thresholds are written into every annotation file
(``relation_rules``) together with the predicate vocabulary (``vocab``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from dsg_env.geometry import AABB
from dsg_env.graph.relation_rules import RelationRules, box_relation, subject_first, support_predicate

__all__ = ["GTRelation", "RelationObject", "gt_relations"]


@dataclass(frozen=True)
class RelationObject:
    """What the rules read of one object.

    Attributes:
        id: object id.
        box: world AABB.
        parent: id of the receptacle it rests on or in (None: the floor / nothing).
        inside: rests inside ``parent`` rather than on it.
    """

    id: str
    box: AABB
    parent: str | None = None
    inside: bool = False


@dataclass(frozen=True)
class GTRelation:
    """One GT triple and the rule that produced it (``support`` / ``under`` / ``above`` / ...)."""

    subject: str
    predicate: str
    object: str
    rule: str

    @property
    def triple(self) -> tuple[str, str, str]:
        return (self.subject, self.predicate, self.object)


def gt_relations(objects: Iterable[RelationObject], rules: RelationRules | None = None) -> list[GTRelation]:
    """GT relations among ``objects`` (see the module docstring for the rules).

    Args:
        objects: the non-structural objects of one stage.
        rules: thresholds (defaults: the rule book's :class:`RelationRules`).

    Returns:
        Relations sorted by ``(subject, predicate, object)``; at most one per unordered pair.

    Raises:
        ValueError: duplicate object ids.
    """
    r = rules or RelationRules()
    objs: Sequence[RelationObject] = sorted(objects, key=lambda o: o.id)
    ids = [o.id for o in objs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"duplicate object ids in GT relation input: {dup}")
    present = set(ids)
    out: list[GTRelation] = []
    related: set[frozenset] = set()
    for o in objs:
        if o.parent is not None and o.parent in present and o.parent != o.id:
            out.append(GTRelation(o.id, support_predicate(o.inside), o.parent, "support"))
            related.add(frozenset((o.id, o.parent)))
    for i, a in enumerate(objs):
        for b in objs[i + 1:]:
            if frozenset((a.id, b.id)) in related:
                continue
            # the smaller box is the subject (ties: the smaller id)
            s, o = (a, b) if subject_first(a.box, a.id, b.box, b.id) else (b, a)
            got = box_relation(s.box, o.box, r)
            if got is not None:  # the rule's name is its predicate
                out.append(GTRelation(s.id, got.predicate, o.id, got.predicate))
                related.add(frozenset((a.id, b.id)))
    return sorted(out, key=lambda t: t.triple)
