"""Perception: per-frame object detections (box, mask, label, score, unit feature).

Detectors (all with ``detect(frame) -> list[Detection]`` and a ``name``):

- ``"oracle"``: ground-truth instance masks of the simulator, text-embedding features (default).
- ``"oracle-noisy"``: the same with :meth:`OracleNoiseConfig.noisy` (missed / spurious detections,
  mask noise, label confusion, score jitter).
- ``"foundation"``: GroundingDINO -> SAM -> CLIP through ``transformers`` (loaded lazily).

:class:`PerceptionConfig` (``kind`` + that detector's config) is how a run names one; it is
``DSGConfig.perception``, and ``make_detector(PerceptionConfig(...))`` builds it.

Importing this package imports neither ``transformers`` nor ``sentence_transformers``; they load on
first use. :func:`label_similarity` (text-embedding cosine, threshold 0.75) is the evaluation's
label comparison.
"""

from __future__ import annotations

from dataclasses import replace

from dsg_env.perception.config import DETECTOR_PRESETS, PerceptionConfig
from dsg_env.perception.detection import (
    Detection,
    Detector,
    box_iou,
    mask_iou,
    mask_to_box,
    validate_detections,
)
from dsg_env.perception.foundation import FoundationConfig, FoundationDetector
from dsg_env.perception.oracle import (
    CONFUSION_GROUPS,
    OracleConfig,
    OracleDetector,
    OracleNoiseConfig,
    object_type,
)
from dsg_env.perception.text import (
    LABEL_MATCH_THRESHOLD,
    TextEmbedder,
    get_text_embedder,
    humanize_label,
    label_similarity,
    similarity_matrix,
)

__all__ = [
    "CONFUSION_GROUPS",
    "DETECTOR_PRESETS",
    "Detection",
    "Detector",
    "FoundationConfig",
    "FoundationDetector",
    "LABEL_MATCH_THRESHOLD",
    "OracleConfig",
    "OracleDetector",
    "OracleNoiseConfig",
    "PerceptionConfig",
    "TextEmbedder",
    "box_iou",
    "get_text_embedder",
    "humanize_label",
    "label_similarity",
    "make_detector",
    "mask_iou",
    "mask_to_box",
    "object_type",
    "similarity_matrix",
    "validate_detections",
]

def make_detector(name: str | PerceptionConfig = "oracle", config=None) -> Detector:
    """Build a detector by preset name, or from a :class:`PerceptionConfig` (its kind and config).

    Args:
        name: ``"oracle"``, ``"oracle-noisy"`` or ``"foundation"``; or a ``PerceptionConfig``
            (then ``config`` must be None).
        config: ``OracleConfig`` for the oracle presets (for ``"oracle-noisy"`` its noise is
            replaced by ``OracleNoiseConfig.noisy(seed=config.noise.seed)`` unless it already
            has noise enabled), ``FoundationConfig`` for ``"foundation"``; ``None`` for defaults.

    Raises:
        ValueError: for an unknown name or a config of the wrong type.
    """
    if isinstance(name, PerceptionConfig):
        if config is not None:
            raise ValueError("make_detector(PerceptionConfig) takes no separate config: it is the PerceptionConfig's")
        name, config = name.validate().kind, name.config
    if name in ("oracle", "oracle-noisy"):
        if config is not None and not isinstance(config, OracleConfig):
            raise ValueError(f"make_detector({name!r}) needs an OracleConfig, got {type(config).__name__}")
        cfg = config or OracleConfig()
        if name == "oracle-noisy" and not cfg.noise.enabled:
            cfg = replace(cfg, noise=OracleNoiseConfig.noisy(seed=cfg.noise.seed))
        return OracleDetector(cfg)
    if name == "foundation":
        if config is not None and not isinstance(config, FoundationConfig):
            raise ValueError(
                f"make_detector('foundation') needs a FoundationConfig, got {type(config).__name__}"
            )
        return FoundationDetector(config)
    raise ValueError(f"unknown detector {name!r}; choose one of {DETECTOR_PRESETS}")
