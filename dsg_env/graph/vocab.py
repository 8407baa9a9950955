"""The spatial-relation vocabulary, shared by the Dyn-THOR ground truth, the reasoners and the metrics.

A relation is a triple ``(subject, predicate, object)``, read "subject <predicate> object":
``("Mug|...", "on", "DiningTable|...")`` is "the mug is on the table".

- ``on``: the subject rests on the object's top surface (support).
- ``in``: the subject is inside the object (a bowl, an open shelf or cabinet).
- ``next to``: both stand side by side on the same level, close together (symmetric).
- ``above``: the subject is higher than the object with horizontal overlap, not touching it.
- ``below``: the inverse of ``above``.
- ``under``: the subject is beneath the object's underside (a box under a table), on the floor.
"""

from __future__ import annotations

__all__ = ["ABOVE", "BELOW", "IN", "INVERSE", "NEXT_TO", "NONE", "ON", "PREDICATES", "SYMMETRIC", "UNDER",
           "VOCAB_VERSION", "as_dict", "check_predicate"]

ON = "on"
IN = "in"
NEXT_TO = "next to"
ABOVE = "above"
BELOW = "below"
UNDER = "under"
NONE = "none"

PREDICATES: tuple[str, ...] = (ON, IN, NEXT_TO, ABOVE, BELOW, UNDER)
SYMMETRIC: frozenset[str] = frozenset({NEXT_TO})
INVERSE: dict[str, str] = {ABOVE: BELOW, BELOW: ABOVE, NEXT_TO: NEXT_TO}
VOCAB_VERSION = 1


def check_predicate(p: str, allow_none: bool = False) -> str:
    """Normalise a predicate (case, spaces, underscores) and check it is in the vocabulary."""
    q = " ".join(str(p).strip().lower().replace("_", " ").split())
    if q == NONE and allow_none:
        return q
    if q not in PREDICATES:
        raise ValueError(f"unknown predicate {p!r}; the vocabulary is {list(PREDICATES)}")
    return q


def as_dict() -> dict:
    """The vocabulary as written into annotation files."""
    return {"version": VOCAB_VERSION, "predicates": list(PREDICATES), "symmetric": sorted(SYMMETRIC),
            "inverse": dict(INVERSE)}
