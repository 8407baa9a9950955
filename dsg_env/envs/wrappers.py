"""Wrappers of :class:`~dsg_env.envs.dynamic_scene.DynamicSceneEnv` (each changes one thing).

- :class:`GymGraphObservation`: the padded graph arrays become one ``gymnasium.spaces.Graph``
  entry ``"graph"`` (variable size, :func:`dsg_env.graph.encode.to_gym_graph`).
- :class:`DropKeys`: remove observation keys (e.g. ``rgb`` for a depth-only policy).
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium import spaces

from dsg_env.graph.encode import to_gym_graph

__all__ = ["GRAPH_KEYS", "DropKeys", "GymGraphObservation"]

GRAPH_KEYS = ("node_feats", "node_mask", "edge_index", "edge_type", "edge_mask")


class GymGraphObservation(gym.ObservationWrapper):
    """Replace the padded graph arrays by ``obs["graph"]``, a ``gymnasium.spaces.GraphInstance``.

    SB3 does not accept ``spaces.Graph``; this is for agents that handle variable-size graphs.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "encoder"):
            raise TypeError(f"GymGraphObservation needs a DynamicSceneEnv, got {type(base).__name__}")
        kept = {k: v for k, v in env.observation_space.spaces.items() if k not in GRAPH_KEYS}
        self.observation_space = spaces.Dict({**kept, "graph": base.encoder.gym_graph_space()})

    def observation(self, observation: dict) -> dict:
        base = self.env.unwrapped
        out = {k: v for k, v in observation.items() if k not in GRAPH_KEYS}
        out["graph"] = to_gym_graph(base.scene_graph, base.encoder, base._frame.T_wc,
                                    goal=base.goal_category if base.has_goal else None)
        return out


class DropKeys(gym.ObservationWrapper):
    """Remove ``keys`` from a Dict observation (and its space)."""

    def __init__(self, env: gym.Env, keys=("rgb",)):
        super().__init__(env)
        missing = [k for k in keys if k not in env.observation_space.spaces]
        if missing:
            raise KeyError(f"DropKeys: {missing} not in the observation keys {list(env.observation_space.spaces)}")
        self.keys = tuple(keys)
        self.observation_space = spaces.Dict({k: v for k, v in env.observation_space.spaces.items()
                                              if k not in self.keys})

    def observation(self, observation: dict) -> dict:
        return {k: v for k, v in observation.items() if k not in self.keys}
