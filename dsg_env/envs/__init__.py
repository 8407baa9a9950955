"""The environment layer: :class:`DynamicSceneEnv` (simulator + relocation events + scene-graph
source -> observations), its wrappers, navigation grid and rendering.

The task ids (``DSG/ObjectSearch-v0`` ...) are registered by ``import tasks`` (the package above
this one; ``dsg_env`` never imports it). Without the import, ``gymnasium.make("tasks:DSG/ObjectSearch-v0")``
imports and registers them on the fly.
"""

from dsg_env.envs.dynamic_scene import ACTIONS, CATEGORIES, DynamicSceneEnv, EnvConfig
from dsg_env.envs.graph_sources import DSG_SOURCES, GRAPH_SOURCES, DSGSourceConfig, ground_truth_graph
from dsg_env.envs.navigation import NavGrid, box_distance_xy
from dsg_env.envs.noisy_graph import NoiseModel

__all__ = [
    "ACTIONS",
    "CATEGORIES",
    "DSG_SOURCES",
    "GRAPH_SOURCES",
    "DSGSourceConfig",
    "DynamicSceneEnv",
    "EnvConfig",
    "NavGrid",
    "NoiseModel",
    "box_distance_xy",
    "ground_truth_graph",
]
