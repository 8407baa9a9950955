"""The geometric reasoner, the offline default: deterministic relations from the boxes and points,
the box predicates of the rule book :mod:`dsg_env.graph.relation_rules` (the ground truth's own)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsg_env.graph.relation_rules import (
    RelationRules,
    box_relation,
    footprint_area,
    footprint_overlap,
    fraction,
    subject_first,
)
from dsg_env.graph.vocab import ABOVE, BELOW, IN, NEXT_TO, ON, UNDER
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.relation import Failure, Relation

__all__ = ["GeometricConfig", "GeometricReasoner"]


@dataclass(frozen=True)
class GeometricConfig:
    """Settings of :class:`GeometricReasoner` ("footprint" = the box's xy rectangle).

    The box predicates (``under``, ``above``/``below``, ``next to``) and the contact tolerance are
    the rule book's (:class:`dsg_env.graph.relation_rules.RelationRules`, the Dyn-THOR ground
    truth's own thresholds); the other fields are this reasoner's inference of support (``on`` /
    ``in``), which the ground truth reads from the simulator's parent receptacle, not from boxes.

    Attributes:
        rules: the rule book's thresholds; ``rules.support_gap`` is also the contact tolerance of
            the point tests (``on``: the subject's bottom within it of the object's top face or of
            object points under the subject).
        min_on_footprint: ``on``: fraction of the subject's footprint over the object's footprint
            (0.4: the value of the former own copy; on Dyn-THOR's exact meshes every support edge
            of four scenes of each kind is recovered with it, tests/relations/test_rel_parity.py).
        min_contained: ``in``: fraction of the subject's box volume inside the object's box.
        min_points: a point test (roof, walls, support, floor) holds with at least this many points.
        shrink: the subject's footprint is shrunk by this fraction per side for the roof and floor
            tests (legs or walls touching the subject's sides are neither).
        min_probe: the footprint probes of the point tests (and the width of the wall sectors) are
            at least this wide (m), centred on the subject, so small subjects still meet enough
            points of a surface sampled every 1-2 cm.
        evidence_bonus: confidence added when the context crop of the subject shows the object
            where the predicate puts it (``on``: below; ``under``: above; ``next to``: left/right).
        prune_indirect_support: ``on`` is direct support: drop ``A on C`` when A is on/in some B
            that is (transitively) on/in C (an apple in a bowl on a table is not "on" the table).
    """

    rules: RelationRules = field(default_factory=RelationRules)
    min_on_footprint: float = 0.4
    min_contained: float = 0.5
    min_points: int = 3
    shrink: float = 0.1
    min_probe: float = 0.08
    evidence_bonus: float = 0.1
    prune_indirect_support: bool = True


def _contained(s: RelationObject, o: RelationObject) -> float:
    lo, hi = np.maximum(s.box.min, o.box.min), np.minimum(s.box.max, o.box.max)
    return fraction(float(np.prod(np.clip(hi - lo, 0.0, None))), s.box.volume)


_EXPECTED_DIRECTION = {ON: {"below"}, UNDER: {"above"}, ABOVE: {"below"}, BELOW: {"above"},
                       NEXT_TO: {"left", "right"}, IN: {"left", "right", "above", "below"}}


class GeometricReasoner:
    """Deterministic relations from geometry (the offline default).

    The smaller object (by box volume, :func:`~dsg_env.graph.relation_rules.subject_first`) is the
    subject of the box predicates; support is tried in both directions. First match wins:

    1. ``under`` of the rule book (:func:`~dsg_env.graph.relation_rules.box_relation`), unless the
       object's points form a *floor* under the subject (then the object holds it: a box in a crate).
    2. Support, inferred from the object's points around the subject: a *roof* (points above the
       subject over its footprint), *walls* (points on all four sides above its support level) and
       a *support* (points at the height of its bottom, under it).

       - ``in``: the subject's box is at least ``min_contained`` inside the object's box, the
         subject is the smaller, and there is a roof or walls (an apple in a bowl, a book on a
         shelf level, soap in a bathtub). Without them a contained subject rests on an open inner
         surface.
       - ``on``: the subject's footprint overlaps the object's (``min_on_footprint``) and its bottom
         touches (within ``rules.support_gap``) the object's top face, its centre above it, or a
         support of the object's points (a mug on a table, a pillow on a sofa's seat).
    3. The rule book's ``above`` / ``below`` / ``next to``.

    So on the ground truth's boxes the box predicates are the ground truth's own; support is what
    the ground truth reads from the simulator and this reasoner must infer.

    Confidence is ``0.5 + 0.4 * score`` (score: the rule's overlap or containment fraction, for
    ``next to`` one minus the relative gap), plus ``evidence_bonus`` when the subject's context
    description shows the object in the expected image direction. Descriptions never change the
    predicate.
    """

    name = "geometric"
    wants_descriptions = True
    deterministic = True  # the same inputs give the same relation: a RelationMemo may keep it

    def __init__(self, config: GeometricConfig | None = None):
        self.config = config or GeometricConfig()
        self.failures: list[Failure] = []

    # -- point tests: the object's points around the subject ----------------------------------
    def _probe(self, s: RelationObject, shrink: float) -> tuple[np.ndarray, np.ndarray]:
        """The subject's footprint shrunk by ``shrink`` per side, at least ``min_probe`` wide."""
        half = np.maximum(s.box.size[:2] * (0.5 - shrink), self.config.min_probe / 2)
        c = s.box.center[:2]
        return c - half, c + half

    def _in_footprint(self, s: RelationObject, o: RelationObject, shrink: float) -> np.ndarray:
        lo, hi = self._probe(s, shrink)
        p = o.points[:, :2]
        return np.all((p >= lo) & (p <= hi), axis=1)

    def _roof(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points above the subject's top, over its (shrunk) footprint: an underside, a shelf board."""
        m = self._in_footprint(s, o, self.config.shrink) & (o.points[:, 2] >= s.box.max[2] - 1e-6)
        return int(m.sum()) >= self.config.min_points

    def _floor(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points under the subject's bottom (+ support_gap), over its (shrunk) footprint."""
        gap = self.config.rules.support_gap
        m = self._in_footprint(s, o, self.config.shrink) & (o.points[:, 2] <= s.box.min[2] + gap)
        return int(m.sum()) >= self.config.min_points

    def _support(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points at the height of the subject's bottom, under its footprint (an inner surface).

        The surface must be above the object's own bottom: two objects standing on the same floor
        do not support each other.
        """
        gap = self.config.rules.support_gap
        if s.box.min[2] <= o.box.min[2] + gap:
            return False
        m = self._in_footprint(s, o, 0.0) & (np.abs(o.points[:, 2] - s.box.min[2]) <= gap)
        return int(m.sum()) >= self.config.min_points

    def _walled(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points on all four sides of the subject, above its support level (a basin, a bowl)."""
        c = self.config
        gap = c.rules.support_gap
        p = o.points
        # Walls rise from the support level: look at the lower half of the subject's height (at
        # least 2 x support_gap), so a table top reaching over a tucked-in chair is not a wall.
        z0 = s.box.min[2] + gap
        z1 = min(s.box.min[2] + max(2 * gap, 0.5 * s.box.size[2]), o.box.max[2])
        band = (p[:, 2] > z0) & (p[:, 2] <= z1)
        # Each side sector spans the subject's own width along the wall (not beyond, so the arms of
        # an armchair are not taken for a front and a back wall).
        lo, hi = self._probe(s, 0.0)
        for ax in (0, 1):
            other = 1 - ax
            side = band & (p[:, other] >= lo[other]) & (p[:, other] <= hi[other])
            if int((side & (p[:, ax] < s.box.min[ax])).sum()) < c.min_points:
                return False
            if int((side & (p[:, ax] > s.box.max[ax])).sum()) < c.min_points:
                return False
        return True

    # -- support rules (subject s, object o) --------------------------------------------------
    def _in(self, s: RelationObject, o: RelationObject) -> float | None:
        if s.box.volume >= o.box.volume:
            return None
        f = _contained(s, o)
        if f < self.config.min_contained:
            return None
        return f if self._roof(s, o) or self._walled(s, o) else None

    def _on(self, s: RelationObject, o: RelationObject) -> float | None:
        c = self.config
        fp = fraction(footprint_overlap(s.box, o.box), footprint_area(s.box))
        if fp < c.min_on_footprint:
            return None
        top_face = abs(s.box.min[2] - o.box.max[2]) <= c.rules.support_gap and s.box.center[2] > o.box.max[2]
        return min(fp, 1.0) if top_face or self._support(s, o) else None

    def decide(self, a: RelationObject, b: RelationObject) -> tuple[str, str, str, float] | None:
        """``(subject_id, predicate, object_id, score)`` for two objects, or ``None``."""
        small, large = (a, b) if subject_first(a.box, a.object_id, b.box, b.object_id) else (b, a)
        box = box_relation(small.box, large.box, self.config.rules)
        if box is not None and box.predicate == UNDER and not self._floor(small, large):
            return small.object_id, UNDER, large.object_id, box.strength
        for rule, pred in ((self._in, IN), (self._on, ON)):
            for s, o in ((small, large), (large, small)):
                score = rule(s, o)
                if score is not None:
                    return s.object_id, pred, o.object_id, score
        if box is not None:
            return small.object_id, box.predicate, large.object_id, box.strength
        return None

    def reason(self, pair, a, b, desc_a=None, desc_b=None) -> Relation | None:
        """The relation of a candidate pair, or ``None``."""
        d = self.decide(a, b)
        if d is None:
            return None
        subj, pred, obj, score = d
        conf = 0.5 + 0.4 * float(np.clip(score, 0.0, 1.0))
        desc = desc_a if subj == a.object_id else desc_b
        if desc is not None and any(n.object_id == obj and n.direction in _EXPECTED_DIRECTION[pred]
                                    for n in desc.neighbours):
            conf += self.config.evidence_bonus
        return Relation(subj, pred, obj, min(conf, 1.0), self.name)

    def refine(self, relations: list[Relation]) -> list[Relation]:
        """Scene-level clean-up after the pairwise decisions (``prune_indirect_support``)."""
        if not self.config.prune_indirect_support:
            return list(relations)
        support: dict[str, set[str]] = {}
        for r in relations:
            if r.predicate in (ON, IN):
                support.setdefault(r.subject, set()).add(r.object)

        def reaches(start: str, goal: str) -> bool:
            seen, stack = {start}, [start]
            while stack:
                for nxt in support.get(stack.pop(), ()):
                    if nxt == goal:
                        return True
                    if nxt not in seen:
                        seen.add(nxt)
                        stack.append(nxt)
            return False

        return [r for r in relations if not (
            r.predicate == ON and any(b != r.object and reaches(b, r.object) for b in support.get(r.subject, ())))]
