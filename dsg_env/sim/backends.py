"""The :class:`~dsg_env.sim.base.EmbodiedSimulator` backends by name (``EnvConfig.simulator``)."""

from __future__ import annotations

from dsg_env.sim.base import EmbodiedSimulator, SimConfig

__all__ = ["SIMULATORS", "config_class", "make_simulator"]

#: ``builtin``: the offline procedural simulator (default); ``ai2thor``: the real AI2-THOR build.
SIMULATORS: tuple[str, ...] = ("builtin", "ai2thor")


def config_class(name: str) -> type[SimConfig]:
    """The config dataclass of backend ``name`` (its fields are the settings ``make_simulator`` takes).

    Raises:
        ValueError: an unknown ``name``.
    """
    if name == "builtin":
        from dsg_env.sim.builtin.simulator import BuiltinConfig

        return BuiltinConfig
    if name == "ai2thor":
        from dsg_env.sim.thor import ThorConfig  # importable without the ai2thor package

        return ThorConfig
    raise ValueError(f"unknown simulator {name!r}; known: {list(SIMULATORS)}")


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
