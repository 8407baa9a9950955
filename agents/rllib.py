"""RLlib registration of the DSG task ids (``ray`` is the optional ``distributed`` extra).

::

    from agents.rllib import register_rllib_envs
    register_rllib_envs()            # "DSG/ObjectSearch-v0" ... usable as RLlib env names
"""

from __future__ import annotations

__all__ = ["register_rllib_envs"]


def _ray_tune():
    try:
        from ray import tune
    except ImportError as e:
        raise ImportError("RLlib support needs ray: pip install -e '.[distributed]'") from e
    return tune


def register_rllib_envs(env_ids=None) -> list[str]:
    """``ray.tune.register_env`` for each id (all registered DSG ids by default); the env config dict
    is passed to ``gymnasium.make`` as keyword arguments. Returns the ids."""
    tune = _ray_tune()
    import gymnasium as gym

    import tasks

    ids = list(env_ids or tasks.ENV_IDS)
    for env_id in ids:
        tune.register_env(env_id, lambda cfg, _id=env_id: gym.make(_id, **dict(cfg or {})))
    return ids
