"""The verdicts of change detection: the paper's node states plus ``uncertain``.

The node states are :class:`dsg_env.graph.state.NodeState` (one home, the lowest layer that needs
them). ``uncertain`` (Eq. 6: ``tau_low < lambda < tau_high``) is a verdict of the current-view stage
only, settled by the optimal-view stage; it never reaches a map object or a graph node.
"""

from dsg_env.graph.state import UNCERTAIN, NodeState

__all__ = ["UNCERTAIN", "NodeState"]
