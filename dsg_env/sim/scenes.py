"""The room kinds and their AI2-THOR scene names: one table for every layer.

``FloorPlan1..30`` are kitchens, ``201..230`` living rooms, ``301..330`` bedrooms and ``401..430``
bathrooms (AI2-THOR's iTHOR numbering, which Dyn-THOR and the built-in simulator share).
"""

from __future__ import annotations

__all__ = ["FLOORPLANS_PER_KIND", "FLOORPLAN_BASE", "ROOM_KINDS", "floorplan_kind", "floorplan_name"]

#: The four room kinds, in the order Dyn-THOR cycles through them (sequence seed % 4).
ROOM_KINDS: tuple[str, ...] = ("kitchen", "living_room", "bedroom", "bathroom")
#: FloorPlan number of a kind's scene ``i`` (1-based) minus ``i``.
FLOORPLAN_BASE: dict[str, int] = {"kitchen": 0, "living_room": 200, "bedroom": 300, "bathroom": 400}
#: Scenes per kind: ``FloorPlan{base + 1}`` .. ``FloorPlan{base + 30}``.
FLOORPLANS_PER_KIND = 30


def floorplan_name(kind: str, index: int) -> str:
    """``"FloorPlan{base + index}"`` of the kind's scene ``index`` (1..30); ``ValueError`` otherwise."""
    if kind not in FLOORPLAN_BASE:
        raise ValueError(f"unknown room kind {kind!r}; expected one of {list(ROOM_KINDS)}")
    if not 1 <= int(index) <= FLOORPLANS_PER_KIND:
        raise ValueError(f"scene index must be in 1..{FLOORPLANS_PER_KIND}, got {index}")
    return f"FloorPlan{FLOORPLAN_BASE[kind] + int(index)}"


def floorplan_kind(number: int) -> str | None:
    """The room kind of a FloorPlan number (``FloorPlan{number}``), None when it is in no kind's range."""
    for kind, lo in FLOORPLAN_BASE.items():
        if lo + 1 <= int(number) <= lo + FLOORPLANS_PER_KIND:
            return kind
    return None
