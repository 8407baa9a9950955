"""Ground-truth spatial relations of Dyn-THOR from the simulator's support graph and the GT boxes.

Two sources, applied per stage to the objects present in that stage (structural surfaces --
floor, walls, ceiling -- are not scene-graph nodes and take part in no relation):

1. **Support** (from the simulator, exact): an object whose parent receptacle is a non-structural
   object gets ``(object, "in", parent)`` when it rests inside the parent (a shelf compartment, a
   cabinet, a basin: ``SimObject.inside``), else ``(object, "on", parent)``. Objects resting on the
   floor get no support edge (the floor is not a node).
2. **Geometric** (from the GT axis-aligned boxes, thresholds in :class:`RelationRules`), for every
   ordered pair without a support edge between them, first rule that fires wins:

   - ``under``: the subject stands on the floor level (its bottom within ``floor_tol`` of the
     object's bottom), at least ``min_under_footprint`` of its footprint lies inside the object's
     footprint, and its top is at least ``support_gap`` below the object's top (a box under a
     table: the object reaches over it).
   - ``above`` / ``below``: the footprints overlap by at least ``min_footprint_overlap`` of the
     smaller footprint and there is a vertical gap in ``(support_gap, max_vertical_gap]`` between
     the lower object's top and the upper object's bottom (not touching, so not ``on``). The
     **smaller** object (box volume) is the subject: ``(small, above, big)`` when the small one is
     higher, else ``(small, below, big)``; one edge per pair (the evaluation matches an inverse
     pair, ``a above b`` == ``b below a``).
   - ``next to``: both stand on the same level (bottoms within ``level_tol``), their height
     intervals overlap by at least ``min_level_overlap`` of the shorter one, their footprints
     overlap by at most ``max_side_footprint_overlap`` of the smaller one and the horizontal gap
     between the footprints is at most ``max_side_gap``. Symmetric; one edge per pair, the smaller
     object as the subject.

The rules are deliberately simple and box-only, so a reasoner can in principle recover every GT
edge from geometry; they are written into every annotation file (``relation_rules``) together
with the predicate vocabulary (``vocab``).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from dsg_env.geometry import AABB
from dsg_env.graph.vocab import ABOVE, BELOW, IN, NEXT_TO, ON, UNDER

__all__ = ["GTRelation", "RelationObject", "RelationRules", "gt_relations"]


@dataclass(frozen=True)
class RelationRules:
    """Thresholds of the geometric GT relations (metres and fractions; footprint = box xy rectangle).

    Attributes:
        support_gap: vertical contact tolerance; ``above``/``below`` need a larger gap.
        max_vertical_gap: largest gap for ``above``/``below``.
        min_footprint_overlap: ``above``/``below``: footprint overlap over the smaller footprint.
        min_under_footprint: ``under``: fraction of the subject's footprint inside the object's.
        floor_tol: ``under``: the two bottoms within this (both stand on the floor).
        level_tol: ``next to``: the two bottoms within this (the same supporting level).
        min_level_overlap: ``next to``: height-interval overlap over the shorter object.
        max_side_gap: ``next to``: largest horizontal gap between the footprints.
        max_side_footprint_overlap: ``next to``: largest footprint overlap over the smaller one.
    """

    support_gap: float = 0.04
    max_vertical_gap: float = 1.0
    min_footprint_overlap: float = 0.3
    min_under_footprint: float = 0.6
    floor_tol: float = 0.05
    level_tol: float = 0.05
    min_level_overlap: float = 0.5
    max_side_gap: float = 0.15
    max_side_footprint_overlap: float = 0.2

    def to_dict(self) -> dict:
        return asdict(self)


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


def _area(b: AABB) -> float:
    return float(max(b.size[0], 0.0) * max(b.size[1], 0.0))


def _fp_overlap(a: AABB, b: AABB) -> float:
    lo = np.maximum(a.min[:2], b.min[:2])
    hi = np.minimum(a.max[:2], b.max[:2])
    return float(np.prod(np.clip(hi - lo, 0.0, None)))


def _side_gap(a: AABB, b: AABB) -> float:
    d = np.maximum(0.0, np.maximum(a.min[:2] - b.max[:2], b.min[:2] - a.max[:2]))
    return float(np.linalg.norm(d))


def _frac(x: float, d: float) -> float:
    return x / d if d > 1e-12 else 0.0


def _geometric(s: AABB, o: AABB, r: RelationRules) -> tuple[str, str] | None:
    """The geometric predicate of the ordered pair ``(s, o)`` with ``s`` the subject, or None."""
    ov = _fp_overlap(s, o)
    # under: s stands on the floor level within o's footprint, below o's top
    if (abs(s.min[2] - o.min[2]) <= r.floor_tol and _frac(ov, _area(s)) >= r.min_under_footprint
            and s.max[2] <= o.max[2] - r.support_gap and o.size[2] > s.size[2]):
        return UNDER, "under"
    small_fp = min(_area(s), _area(o))
    if _frac(ov, small_fp) >= r.min_footprint_overlap:
        gap_up = s.min[2] - o.max[2]  # s over o
        gap_down = o.min[2] - s.max[2]  # s beneath o
        if r.support_gap < gap_up <= r.max_vertical_gap:
            return ABOVE, "above"
        if r.support_gap < gap_down <= r.max_vertical_gap:
            return BELOW, "below"
    if abs(s.min[2] - o.min[2]) <= r.level_tol:
        zo = min(s.max[2], o.max[2]) - max(s.min[2], o.min[2])
        shorter = min(s.size[2], o.size[2])
        if (_frac(zo, shorter) >= r.min_level_overlap and _frac(ov, small_fp) <= r.max_side_footprint_overlap
                and _side_gap(s, o) <= r.max_side_gap):
            return NEXT_TO, "next to"
    return None


def gt_relations(objects: Iterable[RelationObject], rules: RelationRules | None = None) -> list[GTRelation]:
    """GT relations among ``objects`` (see the module docstring for the rules).

    Args:
        objects: the non-structural objects of one stage.
        rules: thresholds (defaults: :class:`RelationRules`).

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
            out.append(GTRelation(o.id, IN if o.inside else ON, o.parent, "support"))
            related.add(frozenset((o.id, o.parent)))
    for i, a in enumerate(objs):
        for b in objs[i + 1:]:
            if frozenset((a.id, b.id)) in related:
                continue
            # the smaller box is the subject (ties: the smaller id)
            s, o = (a, b) if (a.box.volume, a.id) <= (b.box.volume, b.id) else (b, a)
            got = _geometric(s.box, o.box, r)
            if got is not None:
                out.append(GTRelation(s.id, got[0], o.id, got[1]))
                related.add(frozenset((a.id, b.id)))
    return sorted(out, key=lambda t: t.triple)
