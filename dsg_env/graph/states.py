"""The node states of a scene graph (paper: stable, appeared, missing) and their check."""

from __future__ import annotations

from typing import Any

__all__ = ["APPEARED", "MISSING", "NODE_STATES", "STABLE", "check_state"]

STABLE, APPEARED, MISSING = "stable", "appeared", "missing"
NODE_STATES: tuple[str, ...] = (STABLE, APPEARED, MISSING)


def check_state(state: Any) -> str:
    """The normalised state (``" Stable"`` -> ``"stable"``); ValueError naming the known ones."""
    s = str(state).strip().lower()
    if s not in NODE_STATES:
        raise ValueError(f"unknown node state {state!r}; expected one of {list(NODE_STATES)}")
    return s
