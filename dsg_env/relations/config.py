"""Which relation reasoner and which visual describer a run uses: two tagged unions.

- :class:`ReasonerConfig`: ``geometric`` (the offline default, :class:`GeometricConfig`) or ``llm``
  (an OpenAI-compatible chat model, :class:`LLMRelationsConfig`: its prompt settings, the client's
  endpoint and retries, and the reasoner of the pairs the model could not be asked about).
- :class:`DescriberConfig`: ``rule`` (the offline default, :class:`DescribeConfig`) or ``vlm`` (a
  vision-language model, :class:`VLMDescriberConfig`).

Both are fields of ``DSGConfig`` and recorded with every run. :func:`make_reasoner` and
:func:`make_describer` build the objects they name. A run's record holds no API key (the client's
``api_key`` is replaced by ``"<set>"``, see ``DSGConfig.record``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dsg_env.config import TaggedUnion
from dsg_env.relations.describe import DescribeConfig, RuleDescriber, VLMDescriber
from dsg_env.relations.llm_client import ChatClient, LLMConfig
from dsg_env.relations.reason import GeometricConfig, GeometricReasoner, LLMReasoner, LLMReasonerConfig

__all__ = [
    "DESCRIBERS",
    "REASONERS",
    "DescriberConfig",
    "LLMRelationsConfig",
    "ReasonerConfig",
    "VLMDescriberConfig",
    "make_describer",
    "make_reasoner",
]


@dataclass
class LLMRelationsConfig:
    """The LLM reasoner: prompt settings, the chat endpoint, and the fallback reasoner.

    Attributes:
        prompt: :class:`LLMReasonerConfig` (visual context in the prompt, retries, rounding...).
        client: :class:`LLMConfig` (base URL, model, timeouts, cache; None fields come from the
            ``DSG_LLM_*`` environment variables when the client is built).
        fallback: ``geometric``: pairs the model could not be asked about are decided by the
            geometric reasoner (their relations say so in ``source``); ``none``: they get no relation.
    """

    prompt: LLMReasonerConfig = field(default_factory=LLMReasonerConfig)
    client: LLMConfig = field(default_factory=LLMConfig)
    fallback: str = "geometric"

    def validate(self) -> LLMRelationsConfig:
        if self.fallback not in ("geometric", "none"):
            raise ValueError(f"fallback must be 'geometric' or 'none', got {self.fallback!r}")
        return self


@dataclass
class VLMDescriberConfig:
    """The VLM describer: crop settings, the chat endpoint, and the image encoding of the requests."""

    describe: DescribeConfig = field(default_factory=DescribeConfig)
    client: LLMConfig = field(default_factory=LLMConfig)
    image_format: str = "PNG"

    def validate(self) -> VLMDescriberConfig:
        if self.image_format not in ("PNG", "JPEG"):
            raise ValueError(f"image_format must be 'PNG' or 'JPEG', got {self.image_format!r}")
        return self


REASONERS: dict[str, type] = {"geometric": GeometricConfig, "llm": LLMRelationsConfig}
DESCRIBERS: dict[str, type] = {"rule": DescribeConfig, "vlm": VLMDescriberConfig}


@dataclass
class ReasonerConfig(TaggedUnion):
    """The relation reasoner (a tagged union): ``kind`` ``geometric`` | ``llm``, ``config`` its settings
    (None: the kind's defaults)."""

    __variants__ = ("kind", "config", REASONERS)

    kind: str = "geometric"
    config: GeometricConfig | LLMRelationsConfig | None = None


@dataclass
class DescriberConfig(TaggedUnion):
    """The visual describer (a tagged union): ``kind`` ``rule`` | ``vlm``, ``config`` its settings
    (None: the kind's defaults)."""

    __variants__ = ("kind", "config", DESCRIBERS)

    kind: str = "rule"
    config: DescribeConfig | VLMDescriberConfig | None = None


def make_reasoner(config: ReasonerConfig):
    """The reasoner ``config`` names (an ``llm`` one builds its :class:`ChatClient` here)."""
    config.validate()
    c = config.config
    if config.kind == "geometric":
        return GeometricReasoner(c)
    return LLMReasoner(ChatClient(c.client), c.prompt, fallback=GeometricReasoner() if c.fallback == "geometric" else None)


def make_describer(config: DescriberConfig):
    """The describer ``config`` names (a ``vlm`` one builds its :class:`ChatClient` here)."""
    config.validate()
    c = config.config
    if config.kind == "rule":
        return RuleDescriber(c)
    return VLMDescriber(ChatClient(c.client), c.describe, image_format=c.image_format)
