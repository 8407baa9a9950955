"""The :class:`~dsg_env.sim.base.EmbodiedSimulator` backends by name (``EnvConfig.simulator``)."""

from __future__ import annotations

from dsg_env.sim.base import EmbodiedSimulator

__all__ = ["SIMULATORS", "make_simulator"]

#: ``builtin``: the offline procedural simulator (default); ``ai2thor``: the real AI2-THOR build.
SIMULATORS: tuple[str, ...] = ("builtin", "ai2thor")


def make_simulator(name: str, **settings) -> EmbodiedSimulator:
    """A new simulator of backend ``name`` with ``settings`` (fields of its config class).

    Raises:
        ValueError: an unknown ``name``.
        ImportError: ``"ai2thor"`` without the ``ai2thor`` package (one line; a missing Unity build
            is reported on the first ``reset``).
    """
    if name == "builtin":
        from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

        return BuiltinSimulator(BuiltinConfig(**settings))
    if name == "ai2thor":
        import importlib.util

        from dsg_env.sim.thor import INSTALL_HINT, ThorConfig, ThorSimulator

        if importlib.util.find_spec("ai2thor") is None:
            raise ImportError(f"simulator='ai2thor' needs the 'ai2thor' package ({INSTALL_HINT})")
        return ThorSimulator(ThorConfig(**settings))
    raise ValueError(f"unknown simulator {name!r}; known: {list(SIMULATORS)}")
