"""Spatial relation reasoning with visual context (paper, Section "Spatial Relationship Reasoning").

- :mod:`.objects`: :class:`RelationObject` (points, box, best view) and builders from observations.
- :mod:`.candidates`: candidate pairs (3D box IoU with a margin, then the FAISS point-overlap ratio).
- :mod:`.describe`: object- and context-level descriptions (:class:`VLMDescriber`, :class:`RuleDescriber`).
- :mod:`.llm_client`: an OpenAI-compatible chat client with retries and an on-disk cache, over
  :mod:`.transport` (a deadline per exchange, same-origin redirects, the errors).
- :mod:`.reasoner`: the :class:`~.reasoner.Reasoner` protocol; :mod:`.geometric`: :class:`GeometricReasoner`
  (the offline default); :mod:`.llm_reasoner`: :class:`LLMReasoner` (the paper's method).
- :mod:`.reason`: :func:`reason_relations`, the entry: candidates -> descriptions -> reasoning.

The predicates are those of :mod:`dsg_env.graph.vocab`.
"""

from dsg_env.relations.candidates import CandidateConfig, CandidatePair, candidate_pairs, overlap_ratio
from dsg_env.relations.describe import DescribeConfig, ObjectDescription, RuleDescriber, VLMDescriber
from dsg_env.relations.geometric import GeometricConfig, GeometricReasoner
from dsg_env.relations.llm_client import ChatClient, LLMConfig, LLMError
from dsg_env.relations.llm_reasoner import LLMReasoner, LLMReasonerConfig
from dsg_env.relations.objects import (
    Observation,
    RelationObject,
    View,
    build_relation_objects,
    select_best_views,
)
from dsg_env.relations.reason import RelationConfig, RelationReport, reason_relations
from dsg_env.relations.relation import Failure, Relation

__all__ = [
    "CandidateConfig",
    "CandidatePair",
    "ChatClient",
    "DescribeConfig",
    "Failure",
    "GeometricConfig",
    "GeometricReasoner",
    "LLMConfig",
    "LLMError",
    "LLMReasoner",
    "LLMReasonerConfig",
    "ObjectDescription",
    "Observation",
    "Relation",
    "RelationConfig",
    "RelationObject",
    "RelationReport",
    "RuleDescriber",
    "VLMDescriber",
    "View",
    "build_relation_objects",
    "candidate_pairs",
    "overlap_ratio",
    "reason_relations",
    "select_best_views",
]
