"""The scene-graph layer: the :class:`SceneGraph` type, its JSON/GraphML export, the relation
vocabulary (:mod:`.vocab`) and its box rule book (:mod:`.relation_rules`, shared by the Dyn-THOR
ground truth and the geometric reasoner), and the fixed-size encoding for observations."""

from dsg_env.graph.encode import EncoderConfig, GraphEncoder, to_gym_graph
from dsg_env.graph.scene_graph import (
    NODE_STATES,
    SCHEMA_VERSION,
    Edge,
    GraphDiff,
    GraphFormatError,
    ObjectNode,
    RemovedNode,
    SceneGraph,
)
from dsg_env.graph.state import NodeState

__all__ = [
    "NODE_STATES",
    "SCHEMA_VERSION",
    "Edge",
    "EncoderConfig",
    "GraphDiff",
    "GraphEncoder",
    "GraphFormatError",
    "NodeState",
    "ObjectNode",
    "RemovedNode",
    "SceneGraph",
    "to_gym_graph",
]
