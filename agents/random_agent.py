"""The uniform random baseline."""

from __future__ import annotations

import numpy as np

from dsg_env.envs.dynamic_scene import STOP

__all__ = ["RandomAgent"]


class RandomAgent:
    """Uniform over the actions, with ``Stop`` drawn at probability ``stop_prob`` instead.

    Args:
        action_space: the env's ``Discrete`` action space.
        stop_prob: probability of ``Stop`` each step (the uniform share when None).
        seed: seed of the agent's own generator.
    """

    def __init__(self, action_space, stop_prob: float | None = 0.01, seed: int | None = None):
        self.n = int(action_space.n)
        if stop_prob is not None and not 0.0 <= stop_prob <= 1.0:
            raise ValueError(f"stop_prob must be in [0, 1], got {stop_prob}")
        self.stop_prob = stop_prob
        self.rng = np.random.default_rng(seed)

    def reset(self, obs=None, info=None) -> None:
        pass

    def act(self, obs=None, info=None) -> int:
        if self.stop_prob is None:
            return int(self.rng.integers(self.n))
        if self.rng.random() < self.stop_prob:
            return STOP
        return int(self.rng.choice([a for a in range(self.n) if a != STOP]))
