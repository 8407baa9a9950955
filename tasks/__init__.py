"""Embodied tasks in changing rooms, registered with Gymnasium on import (like Minigrid).

``import tasks`` runs :func:`register_envs` (the gymnasium 1.x idiom: ``import tasks;
gymnasium.register_envs(tasks)``, which also keeps linters from dropping the import); then
``gymnasium.make("DSG/ObjectSearch-v0")``. Without the import,
``gymnasium.make("tasks:DSG/ObjectSearch-v0")`` imports this package first (gymnasium 1.x no longer
loads plugin entry points, so nothing else does).

``spec.max_episode_steps`` is each task's default ``max_steps`` (500; ChangeQuery 200), so
``gymnasium.make`` wraps the env in a ``TimeLimit`` at the same step as its own truncation. A longer
episode needs both: ``gymnasium.make(id, max_steps=1000, max_episode_steps=1000)``.
Any :class:`~dsg_env.envs.EnvConfig` field is a ``make`` keyword, e.g. ``graph_source="oracle"``,
``graph_every=5``, ``scene="FloorPlan1"``.

Ids (changing an id's meaning bumps its version):

- ``DSG/ObjectSearch-v0``, ``DSG/MovedObjectSearch-v0``, ``DSG/ChangeQuery-v0``: any room kind;
- ``DSG/<Task>-Kitchen-v0``, ``-LivingRoom-v0``, ``-Bedroom-v0``, ``-Bathroom-v0``: one room kind.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS", "MAX_STEPS", "TASKS", "register_envs"]

#: task name -> entry point.
TASKS: dict[str, str] = {
    "ObjectSearch": "tasks.object_search:ObjectSearchEnv",
    "MovedObjectSearch": "tasks.object_search:MovedObjectSearchEnv",
    "ChangeQuery": "tasks.change_query:ChangeQueryEnv",
}
#: task name -> its default ``max_steps`` (the registered ``max_episode_steps``).
MAX_STEPS: dict[str, int] = {"ObjectSearch": 500, "MovedObjectSearch": 500, "ChangeQuery": 200}
_KINDS = {"": "any", "-Kitchen": "kitchen", "-LivingRoom": "living_room", "-Bedroom": "bedroom",
          "-Bathroom": "bathroom"}

ENV_IDS: list[str] = []


def register_envs() -> list[str]:
    """Register every ``DSG/...-v0`` id (idempotent); returns the ids."""
    ids = []
    for task, entry in TASKS.items():
        for suffix, kind in _KINDS.items():
            env_id = f"DSG/{task}{suffix}-v0"
            if env_id not in registry:
                register(id=env_id, entry_point=entry, kwargs={"scene": kind}, max_episode_steps=MAX_STEPS[task])
            ids.append(env_id)
    return ids


ENV_IDS.extend(register_envs())
