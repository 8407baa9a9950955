"""dsg-env: dynamic 3D scene graphs for embodied agents in changing indoor scenes.

The layers (imports point down; ``lint-imports`` checks the contract in ``pyproject.toml``):
geometry, io, config -> graph -> sim -> data -> perception -> splat -> viz -> mapping -> change -> relations
-> eval -> pipeline -> envs -> bench -> cli. See ``DESIGN.md`` of the project.

The root exports the four entry types, each imported on first access (PEP 562), so ``import
dsg_env`` (and ``dsg --help``) loads neither torch nor open3d:

- :class:`DSG`, :class:`DSGConfig` (:mod:`dsg_env.pipeline`): the mapping pipeline and its config.
- :class:`SceneGraph` (:mod:`dsg_env.graph.scene_graph`): the one scene-graph type.
- :class:`DynThorSequence` (:mod:`dsg_env.data.dynthor`): one Dyn-THOR benchmark sequence.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

__all__ = ["DSG", "DSGConfig", "DynThorSequence", "SceneGraph", "__version__"]

# name -> the module that defines it; resolved by name in __getattr__, so importing the root
# imports no layer (and the lower layers' ``from dsg_env import __version__`` stays an import of
# this file only)
_LAZY = {
    "DSG": "dsg_env.pipeline",
    "DSGConfig": "dsg_env.pipeline",
    "SceneGraph": "dsg_env.graph.scene_graph",
    "DynThorSequence": "dsg_env.data.dynthor",
}


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value  # later lookups skip __getattr__
        return value
    raise AttributeError(f"module 'dsg_env' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
