"""Spatial relation reasoning over candidate pairs (paper, Section "Spatial Relationship Reasoning"):
:func:`reason_relations`, the entry the pipeline calls (candidates -> descriptions -> reasoning).

Two reasoners decide one relation (or none) per candidate pair (:class:`~.reasoner.Reasoner`), in
the vocabulary of :mod:`dsg_env.graph.vocab`:

- :class:`~.llm_reasoner.LLMReasoner`: the paper's method through an OpenAI-compatible chat API;
  with ``visual_context=False`` it gets labels and geometry only (the paper's "w/o visual context").
- :class:`~.geometric.GeometricReasoner`: the offline default, deterministic rules on the boxes and
  points: the box predicates of the rule book :mod:`dsg_env.graph.relation_rules` (the ground truth's own).

Both, their configs and the protocol are re-exported here (their former home).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from dsg_env.relations.candidates import CandidateConfig, CandidatePair, candidate_pairs
from dsg_env.relations.describe import ObjectDescription
from dsg_env.relations.geometric import GeometricConfig, GeometricReasoner
from dsg_env.relations.llm_client import ChatClient
from dsg_env.relations.llm_reasoner import DEFINITIONS, SYSTEM_PROMPT, LLMReasoner, LLMReasonerConfig
from dsg_env.relations.memo import RelationMemo
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.reasoner import Reasoner
from dsg_env.relations.relation import Failure, Relation

__all__ = [
    "DEFINITIONS",
    "SYSTEM_PROMPT",
    "GeometricConfig",
    "GeometricReasoner",
    "LLMReasoner",
    "LLMReasonerConfig",
    "Reasoner",
    "RelationConfig",
    "RelationReport",
    "reason_relations",
]


@dataclass
class RelationConfig:
    """Settings of :func:`reason_relations`.

    Attributes:
        candidates: candidate-pair thresholds.
        min_confidence: relations below this confidence are dropped.
    """

    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    min_confidence: float = 0.0


@dataclass
class RelationReport:
    """What happened in one :func:`reason_relations` call.

    Attributes:
        reasoner, describer: names of the components (``describer`` is ``None`` when unused).
        n_objects, n_candidates, n_relations: counts.
        predicates: relations per predicate.
        candidates: the candidate pairs.
        failures: describer and reasoner failures.
        timings: seconds for ``candidates``, ``describe``, ``reason`` and ``total``.
        llm: ``requests_sent``, ``cache_hits`` and ``retries`` of the chat clients involved.
        fallback: name of the reasoner that decided the pairs the main one could not (``None``
            when there is none).
        n_fallback: pairs decided by it in this call.
    """

    reasoner: str
    describer: str | None
    n_objects: int
    n_candidates: int
    n_relations: int
    predicates: dict[str, int]
    candidates: list[CandidatePair]
    failures: list[Failure]
    timings: dict[str, float]
    llm: dict[str, int]
    fallback: str | None = None
    n_fallback: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["failures"] = [f.to_dict() for f in self.failures]
        return d

    def graph_meta(self) -> dict:
        """What a scene graph records of how its edges were made (``SceneGraph.meta["relations"]``)."""
        return {"reasoner": self.reasoner, "fallback": self.fallback, "n_fallback": self.n_fallback,
                "n_candidates": self.n_candidates, "n_failures": len(self.failures)}


def _clients(*components) -> list[ChatClient]:
    out: list[ChatClient] = []
    for c in components:
        cl = getattr(c, "client", None)
        if isinstance(cl, ChatClient) and all(cl is not x for x in out):
            out.append(cl)
    return out


def reason_relations(
    objects: Sequence[RelationObject],
    reasoner: Reasoner | None = None,
    describer=None,
    config: RelationConfig | None = None,
    memo: RelationMemo | None = None,
) -> tuple[list[Relation], RelationReport]:
    """Candidate pairs, visual descriptions and one relation per pair.

    Args:
        objects: the scene's objects (unique ids).
        reasoner: :class:`GeometricReasoner` (default) or :class:`LLMReasoner`.
        describer: ``RuleDescriber`` / ``VLMDescriber`` or ``None``; only objects of candidate pairs
            are described, and only when the reasoner wants descriptions.
        config: thresholds.
        memo: reuse the candidate tests, descriptions and relations of objects that did not change
            since the memo's last call (:mod:`dsg_env.relations.memo`); the result is the same.

    Returns:
        ``(relations, report)``: relations in candidate order, at most one per pair.
    """
    cfg = config or RelationConfig()
    reasoner = reasoner if reasoner is not None else GeometricReasoner()
    ids = [o.object_id for o in objects]
    if len(set(ids)) != len(ids):
        raise ValueError(f"duplicate object ids: {sorted({i for i in ids if ids.count(i) > 1})}")
    clients = _clients(reasoner, describer)
    before = [(c.requests_sent, c.cache_hits, c.retries) for c in clients]
    n_fail_r = len(reasoner.failures)
    n_fail_d = len(getattr(describer, "failures", []))
    n_fallback0 = int(getattr(reasoner, "fallback_count", 0))
    t0 = time.perf_counter()
    if memo is not None:
        memo.begin(objects)
    pairs = candidate_pairs(objects, cfg.candidates, memo)
    t1 = time.perf_counter()
    descs: dict[str, ObjectDescription] = {}
    use_desc = describer is not None and getattr(reasoner, "wants_descriptions", False)
    if use_desc:
        involved = [objects[k] for k in sorted({k for p in pairs for k in (p.i, p.j)})]
        if memo is not None and getattr(describer, "deterministic", False):
            tag = (describer.name, repr(getattr(describer, "config", None)))
            descs = {o.object_id: memo.get(("describe", tag, memo.key_of(o)), lambda o=o: describer.describe(o))
                     for o in involved}
        else:
            descs = describer.describe_all(involved)
    t2 = time.perf_counter()
    rels: list[Relation] = []
    keep = memo is not None and getattr(reasoner, "deterministic", False)
    tag = (reasoner.name, repr(getattr(reasoner, "config", None)))
    for p in pairs:
        a, b = objects[p.i], objects[p.j]
        da, db = descs.get(a.object_id), descs.get(b.object_id)
        if keep:
            key = ("reason", tag, repr(p), memo.key_of(a), memo.key_of(b), repr(da), repr(db))
            r = memo.get(key, lambda p=p, a=a, b=b, da=da, db=db: reasoner.reason(p, a, b, da, db))
        else:
            r = reasoner.reason(p, a, b, da, db)
        if r is not None and r.confidence >= cfg.min_confidence:
            rels.append(r)
    if memo is not None:
        memo.end()
    refine = getattr(reasoner, "refine", None)
    if callable(refine):
        rels = refine(rels)
    t3 = time.perf_counter()
    failures = list(getattr(describer, "failures", [])[n_fail_d:]) + list(reasoner.failures[n_fail_r:])
    llm = {"requests_sent": 0, "cache_hits": 0, "retries": 0}
    for c, (r0, h0, y0) in zip(clients, before):
        llm["requests_sent"] += c.requests_sent - r0
        llm["cache_hits"] += c.cache_hits - h0
        llm["retries"] += c.retries - y0
    report = RelationReport(
        reasoner=reasoner.name,
        describer=describer.name if use_desc else None,
        n_objects=len(objects),
        n_candidates=len(pairs),
        n_relations=len(rels),
        predicates=dict(Counter(r.predicate for r in rels)),
        candidates=pairs,
        failures=failures,
        timings={"candidates": t1 - t0, "describe": t2 - t1, "reason": t3 - t2, "total": t3 - t0},
        llm=llm,
        fallback=getattr(getattr(reasoner, "fallback", None), "name", None),
        n_fallback=int(getattr(reasoner, "fallback_count", 0)) - n_fallback0,
    )
    return rels, report
