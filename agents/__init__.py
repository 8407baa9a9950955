"""Agents for the DSG tasks: a random baseline, a graph-guided planner and SB3 PPO with a
scene-graph features extractor (``agents.extractors``, ``agents.ppo``; need stable-baselines3).

The agents are imported on first use (``from agents import GraphPlannerAgent``), so that
``agents.commands``, which ``dsg --help`` loads, does not import the environments (torch, open3d).
"""

import importlib

__all__ = ["GraphPlannerAgent", "RandomAgent"]

_MODULES = {"GraphPlannerAgent": "agents.planner", "RandomAgent": "agents.random_agent"}


def __getattr__(name: str):
    if name in _MODULES:
        return getattr(importlib.import_module(_MODULES[name]), name)
    raise AttributeError(f"module 'agents' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
