"""Which detector a run uses, with its settings: one tagged union, :class:`PerceptionConfig`.

``PerceptionConfig(kind="oracle-noisy")`` is the oracle with :meth:`OracleNoiseConfig.noisy`;
``PerceptionConfig(kind="foundation", config=FoundationConfig(box_threshold=0.3))`` the
GroundingDINO + SAM + CLIP pipeline with a changed threshold. The variant's configuration is
recorded with the run (``DSGConfig.to_dict``), so a result names the noise levels or the models
that produced it, not only a preset name.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from dsg_env.config import TaggedUnion
from dsg_env.perception.foundation import FoundationConfig
from dsg_env.perception.oracle import OracleConfig, OracleNoiseConfig

__all__ = ["DETECTOR_PRESETS", "PerceptionConfig"]

#: The detector kinds, each with the type of its configuration.
_VARIANTS: dict[str, type] = {"oracle": OracleConfig, "oracle-noisy": OracleConfig, "foundation": FoundationConfig}
DETECTOR_PRESETS: tuple[str, ...] = tuple(_VARIANTS)


@dataclass
class PerceptionConfig(TaggedUnion):
    """The detector of a run (a tagged union: ``kind`` names the variant, ``config`` holds its settings).

    Attributes:
        kind: ``oracle`` (ground-truth instance masks), ``oracle-noisy`` (the same with the noise
            model on), ``foundation`` (GroundingDINO + SAM + CLIP).
        config: an :class:`OracleConfig` for the oracle kinds, a :class:`FoundationConfig` for
            ``foundation``; None: the kind's default (``oracle-noisy``: noise
            :meth:`OracleNoiseConfig.noisy`). An oracle noise ``seed`` of None is filled by ``DSG``
            from the run's root seed (``DSGConfig.seed``).
    """

    __variants__ = ("kind", "config", _VARIANTS)

    kind: str = "oracle"
    config: OracleConfig | FoundationConfig | None = None

    @classmethod
    def default_value(cls, tag: str) -> OracleConfig | FoundationConfig:
        return default_config(tag)


def default_config(kind: str) -> OracleConfig | FoundationConfig:
    """The default configuration of a detector kind (``oracle-noisy``: the noise preset, seed unset)."""
    if kind == "oracle":
        return OracleConfig()
    if kind == "oracle-noisy":
        return OracleConfig(noise=OracleNoiseConfig.noisy())
    if kind == "foundation":
        return FoundationConfig()
    raise ValueError(f"unknown detector {kind!r}; choose one of {list(DETECTOR_PRESETS)}")


def with_noise_seed(config: PerceptionConfig, seed: int) -> PerceptionConfig:
    """A copy whose oracle noise seed is ``seed`` where it is unset (None); other kinds unchanged."""
    c = config.config
    if isinstance(c, OracleConfig) and c.noise.seed is None:
        return replace(config, config=replace(c, noise=replace(c.noise, seed=int(seed))))
    return config
