"""The object change states of the paper (Sec. III-B): one enum, used by every layer above.

:class:`NodeState` is str-valued, so a state compares equal to its text (``NodeState.STABLE ==
"stable"``), hashes like it (a dict keyed by ``"stable"`` finds it), and is written to JSON as the
plain string; ``NodeState("missing")`` parses one. ``uncertain`` is not a node state: it exists only
inside the current-view stage of change detection (:data:`UNCERTAIN`, kept here beside the states
because the figures colour it too).
"""

from __future__ import annotations

from enum import Enum

__all__ = ["NODE_STATES", "UNCERTAIN", "NodeState"]


class NodeState(str, Enum):
    """``stable`` (seen where it was), ``appeared`` (new in this stage), ``missing`` (gone from its place)."""

    STABLE = "stable"
    APPEARED = "appeared"
    MISSING = "missing"

    def __str__(self) -> str:  # "stable", not "NodeState.STABLE" (f-strings, messages, file names)
        return self.value

    __format__ = str.__format__

    @classmethod
    def parse(cls, state) -> NodeState:
        """``state`` (a NodeState or its text, any case, surrounding blanks ignored) as a NodeState;
        ``ValueError`` naming the known states otherwise."""
        try:
            return cls(str(state).strip().lower())
        except ValueError:
            raise ValueError(f"unknown node state {state!r}; expected one of {list(NODE_STATES)}") from None


#: The states in their canonical order (the graph encoding's one-hot order).
NODE_STATES: tuple[NodeState, ...] = tuple(NodeState)

#: Eq. 6's third verdict (``tau_low < lambda < tau_high``): a current-view result only, settled by the
#: optimal-view stage; never the state of a map object or a graph node.
UNCERTAIN = "uncertain"
