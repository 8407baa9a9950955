"""The rule book of spatial relations between boxes: what ``under`` / ``above`` / ``below`` / ``next to`` are.

One place for the box predicates of :mod:`dsg_env.graph.vocab`, read by both sides of Table III:
the Dyn-THOR ground truth (:mod:`dsg_env.data.gt_relations`) applies them to the simulator's exact
boxes, the geometric reasoner (:mod:`dsg_env.relations.geometric`) to the map's boxes, so on perfect
boxes the reasoner reproduces every box-defined ground-truth edge. ``on`` and ``in`` are support:
the ground truth reads them from the simulator's parent receptacle, which a box does not show; the
reasoner infers them from the object's points (:class:`dsg_env.relations.geometric.GeometricReasoner`),
using this book's contact tolerance ``support_gap``.

Rules for an ordered pair ``(s, o)`` with ``s`` the subject (the **smaller** box by volume, ties by
the smaller id: :func:`subject_first`); first rule that fires wins, "footprint" = the box's xy
rectangle, thresholds in :class:`RelationRules`:

- ``under``: the subject stands on the floor level (its bottom within ``floor_tol`` of the
  object's bottom), at least ``min_under_footprint`` of its footprint lies inside the object's
  footprint, and its top is at least ``support_gap`` below the object's top (a box under a table:
  the object reaches over it).
- ``above`` / ``below``: the footprints overlap by at least ``min_footprint_overlap`` of the
  smaller footprint and there is a vertical gap in ``(support_gap, max_vertical_gap]`` between the
  lower object's top and the upper object's bottom (not touching, so not ``on``): ``(s, above, o)``
  when the subject is higher, else ``(s, below, o)``. The evaluation matches the inverse pair.
- ``next to``: both stand on the same level (bottoms within ``level_tol``), their height intervals
  overlap by at least ``min_level_overlap`` of the shorter one, their footprints overlap by at most
  ``max_side_footprint_overlap`` of the smaller one and the horizontal gap between the footprints
  is at most ``max_side_gap``. Symmetric.

The thresholds are the ground truth's (they are written into every Dyn-THOR annotation file as
``relation_rules``): changing one changes the generated benchmark.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dsg_env.geometry import AABB
from dsg_env.graph.vocab import ABOVE, BELOW, IN, NEXT_TO, ON, UNDER

__all__ = [
    "BoxRelation",
    "RelationRules",
    "box_relation",
    "footprint_area",
    "footprint_overlap",
    "fraction",
    "side_gap",
    "subject_first",
    "support_predicate",
]


@dataclass(frozen=True)
class RelationRules:
    """Thresholds of the box predicates (metres and fractions; footprint = box xy rectangle).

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
class BoxRelation:
    """A box predicate of a pair and how clearly it holds.

    Attributes:
        predicate: ``under``, ``above``, ``below`` or ``next to``.
        strength: in ``[0, 1]``: the footprint fraction of ``under`` / ``above`` / ``below``, one
            minus the relative side gap of ``next to`` (a reasoner's confidence reads it).
    """

    predicate: str
    strength: float


def footprint_area(b: AABB) -> float:
    return float(max(b.size[0], 0.0) * max(b.size[1], 0.0))


def footprint_overlap(a: AABB, b: AABB) -> float:
    """Area of the intersection of the two footprints."""
    lo = np.maximum(a.min[:2], b.min[:2])
    hi = np.minimum(a.max[:2], b.max[:2])
    return float(np.prod(np.clip(hi - lo, 0.0, None)))


def side_gap(a: AABB, b: AABB) -> float:
    """Horizontal distance between the two footprints (0 when they touch or overlap)."""
    d = np.maximum(0.0, np.maximum(a.min[:2] - b.max[:2], b.min[:2] - a.max[:2]))
    return float(np.linalg.norm(d))


def fraction(x: float, d: float) -> float:
    """``x / d``, 0 for a degenerate denominator."""
    return x / d if d > 1e-12 else 0.0


def subject_first(a: AABB, a_id: str, b: AABB, b_id: str) -> bool:
    """Whether ``a`` is the subject of the pair: the smaller box by volume, ties by the smaller id."""
    return (a.volume, a_id) <= (b.volume, b_id)


def support_predicate(inside: bool) -> str:
    """The predicate of a support: ``in`` a compartment (shelf level, cabinet, basin), else ``on``."""
    return IN if inside else ON


def box_relation(s: AABB, o: AABB, rules: RelationRules | None = None) -> BoxRelation | None:
    """The box predicate of the ordered pair ``(s, o)``, ``s`` the subject (see the module docstring)."""
    r = rules or RelationRules()
    ov = footprint_overlap(s, o)
    under = fraction(ov, footprint_area(s))
    if (abs(s.min[2] - o.min[2]) <= r.floor_tol and under >= r.min_under_footprint
            and s.max[2] <= o.max[2] - r.support_gap and o.size[2] > s.size[2]):
        return BoxRelation(UNDER, min(under, 1.0))
    small_fp = min(footprint_area(s), footprint_area(o))
    stacked = fraction(ov, small_fp)
    if stacked >= r.min_footprint_overlap:
        gap_up = s.min[2] - o.max[2]  # s over o
        gap_down = o.min[2] - s.max[2]  # s beneath o
        if r.support_gap < gap_up <= r.max_vertical_gap:
            return BoxRelation(ABOVE, min(stacked, 1.0))
        if r.support_gap < gap_down <= r.max_vertical_gap:
            return BoxRelation(BELOW, min(stacked, 1.0))
    if abs(s.min[2] - o.min[2]) <= r.level_tol:
        zo = min(s.max[2], o.max[2]) - max(s.min[2], o.min[2])
        shorter = min(s.size[2], o.size[2])
        gap = side_gap(s, o)
        if (fraction(zo, shorter) >= r.min_level_overlap and stacked <= r.max_side_footprint_overlap
                and gap <= r.max_side_gap):
            return BoxRelation(NEXT_TO, 1.0 - fraction(gap, r.max_side_gap) if r.max_side_gap > 0 else 1.0)
    return None
