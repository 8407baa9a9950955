"""Spatial relation reasoning over candidate pairs (paper, Section "Spatial Relationship Reasoning").

"For each candidate pair, the 3D geometric information, semantic labels, and multi-granularity
visual descriptions are jointly provided to the LLM ... The LLM combines geometric cues, including
relative position, height difference, and spatial overlap, with the visual context." Two reasoners
decide one relation (or none) per candidate pair, in the vocabulary of :mod:`dsg_env.graph.vocab`:

- :class:`LLMReasoner`: the paper's method through an OpenAI-compatible chat API; with
  ``visual_context=False`` it gets labels and geometry only (the paper's "w/o visual context").
- :class:`GeometricReasoner`: the offline default, deterministic rules on the boxes and points: the
  box predicates of the rule book :mod:`dsg_env.graph.relation_rules` (the ground truth's own).

:func:`reason_relations` is the entry the pipeline calls: candidates -> descriptions -> reasoning.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Protocol

import numpy as np

from dsg_env.graph.relation_rules import (
    RelationRules,
    box_relation,
    footprint_area,
    footprint_overlap,
    fraction,
    subject_first,
)
from dsg_env.graph.vocab import ABOVE, BELOW, IN, NEXT_TO, NONE, ON, PREDICATES, UNDER, check_predicate
from dsg_env.relations.candidates import CandidateConfig, CandidatePair, candidate_pairs
from dsg_env.relations.describe import ObjectDescription, context_box, mask_box
from dsg_env.relations.llm_client import ChatClient, LLMError, image_part, text_part
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.relation import AnswerError, Failure, Relation, parse_json_answer

__all__ = [
    "GeometricConfig",
    "GeometricReasoner",
    "LLMReasoner",
    "LLMReasonerConfig",
    "Reasoner",
    "RelationConfig",
    "RelationReport",
    "reason_relations",
]


class Reasoner(Protocol):
    """What :func:`reason_relations` needs from a reasoner."""

    name: str
    failures: list[Failure]
    wants_descriptions: bool

    def reason(
        self,
        pair: CandidatePair,
        a: RelationObject,
        b: RelationObject,
        desc_a: ObjectDescription | None = None,
        desc_b: ObjectDescription | None = None,
    ) -> Relation | None: ...


# ---------------------------------------------------------------------------------------------
# Geometric reasoner
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeometricConfig:
    """Settings of :class:`GeometricReasoner` ("footprint" = the box's xy rectangle).

    The box predicates (``under``, ``above``/``below``, ``next to``) and the contact tolerance are
    the rule book's (:class:`dsg_env.graph.relation_rules.RelationRules`, the Dyn-THOR ground
    truth's own thresholds); the other fields are this reasoner's inference of support (``on`` /
    ``in``), which the ground truth reads from the simulator's parent receptacle, not from boxes.

    Attributes:
        rules: the rule book's thresholds; ``rules.support_gap`` is also the contact tolerance of
            the point tests (``on``: the subject's bottom within it of the object's top face or of
            object points under the subject).
        min_on_footprint: ``on``: fraction of the subject's footprint over the object's footprint
            (0.4: the value of the former own copy; on Dyn-THOR's exact meshes every support edge
            of four scenes of each kind is recovered with it, tests/relations/test_rel_parity.py).
        min_contained: ``in``: fraction of the subject's box volume inside the object's box.
        min_points: a point test (roof, walls, support, floor) holds with at least this many points.
        shrink: the subject's footprint is shrunk by this fraction per side for the roof and floor
            tests (legs or walls touching the subject's sides are neither).
        min_probe: the footprint probes of the point tests (and the width of the wall sectors) are
            at least this wide (m), centred on the subject, so small subjects still meet enough
            points of a surface sampled every 1-2 cm.
        evidence_bonus: confidence added when the context crop of the subject shows the object
            where the predicate puts it (``on``: below; ``under``: above; ``next to``: left/right).
        prune_indirect_support: ``on`` is direct support: drop ``A on C`` when A is on/in some B
            that is (transitively) on/in C (an apple in a bowl on a table is not "on" the table).
    """

    rules: RelationRules = field(default_factory=RelationRules)
    min_on_footprint: float = 0.4
    min_contained: float = 0.5
    min_points: int = 3
    shrink: float = 0.1
    min_probe: float = 0.08
    evidence_bonus: float = 0.1
    prune_indirect_support: bool = True


def _contained(s: RelationObject, o: RelationObject) -> float:
    lo, hi = np.maximum(s.box.min, o.box.min), np.minimum(s.box.max, o.box.max)
    return fraction(float(np.prod(np.clip(hi - lo, 0.0, None))), s.box.volume)


_EXPECTED_DIRECTION = {ON: {"below"}, UNDER: {"above"}, ABOVE: {"below"}, BELOW: {"above"},
                       NEXT_TO: {"left", "right"}, IN: {"left", "right", "above", "below"}}


class GeometricReasoner:
    """Deterministic relations from geometry (the offline default).

    The smaller object (by box volume, :func:`~dsg_env.graph.relation_rules.subject_first`) is the
    subject of the box predicates; support is tried in both directions. First match wins:

    1. ``under`` of the rule book (:func:`~dsg_env.graph.relation_rules.box_relation`), unless the
       object's points form a *floor* under the subject (then the object holds it: a box in a crate).
    2. Support, inferred from the object's points around the subject: a *roof* (points above the
       subject over its footprint), *walls* (points on all four sides above its support level) and
       a *support* (points at the height of its bottom, under it).

       - ``in``: the subject's box is at least ``min_contained`` inside the object's box, the
         subject is the smaller, and there is a roof or walls (an apple in a bowl, a book on a
         shelf level, soap in a bathtub). Without them a contained subject rests on an open inner
         surface.
       - ``on``: the subject's footprint overlaps the object's (``min_on_footprint``) and its bottom
         touches (within ``rules.support_gap``) the object's top face, its centre above it, or a
         support of the object's points (a mug on a table, a pillow on a sofa's seat).
    3. The rule book's ``above`` / ``below`` / ``next to``.

    So on the ground truth's boxes the box predicates are the ground truth's own; support is what
    the ground truth reads from the simulator and this reasoner must infer.

    Confidence is ``0.5 + 0.4 * score`` (score: the rule's overlap or containment fraction, for
    ``next to`` one minus the relative gap), plus ``evidence_bonus`` when the subject's context
    description shows the object in the expected image direction. Descriptions never change the
    predicate.
    """

    name = "geometric"
    wants_descriptions = True

    def __init__(self, config: GeometricConfig | None = None):
        self.config = config or GeometricConfig()
        self.failures: list[Failure] = []

    # -- point tests: the object's points around the subject ----------------------------------
    def _probe(self, s: RelationObject, shrink: float) -> tuple[np.ndarray, np.ndarray]:
        """The subject's footprint shrunk by ``shrink`` per side, at least ``min_probe`` wide."""
        half = np.maximum(s.box.size[:2] * (0.5 - shrink), self.config.min_probe / 2)
        c = s.box.center[:2]
        return c - half, c + half

    def _in_footprint(self, s: RelationObject, o: RelationObject, shrink: float) -> np.ndarray:
        lo, hi = self._probe(s, shrink)
        p = o.points[:, :2]
        return np.all((p >= lo) & (p <= hi), axis=1)

    def _roof(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points above the subject's top, over its (shrunk) footprint: an underside, a shelf board."""
        m = self._in_footprint(s, o, self.config.shrink) & (o.points[:, 2] >= s.box.max[2] - 1e-6)
        return int(m.sum()) >= self.config.min_points

    def _floor(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points under the subject's bottom (+ support_gap), over its (shrunk) footprint."""
        gap = self.config.rules.support_gap
        m = self._in_footprint(s, o, self.config.shrink) & (o.points[:, 2] <= s.box.min[2] + gap)
        return int(m.sum()) >= self.config.min_points

    def _support(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points at the height of the subject's bottom, under its footprint (an inner surface).

        The surface must be above the object's own bottom: two objects standing on the same floor
        do not support each other.
        """
        gap = self.config.rules.support_gap
        if s.box.min[2] <= o.box.min[2] + gap:
            return False
        m = self._in_footprint(s, o, 0.0) & (np.abs(o.points[:, 2] - s.box.min[2]) <= gap)
        return int(m.sum()) >= self.config.min_points

    def _walled(self, s: RelationObject, o: RelationObject) -> bool:
        """Object points on all four sides of the subject, above its support level (a basin, a bowl)."""
        c = self.config
        gap = c.rules.support_gap
        p = o.points
        # Walls rise from the support level: look at the lower half of the subject's height (at
        # least 2 x support_gap), so a table top reaching over a tucked-in chair is not a wall.
        z0 = s.box.min[2] + gap
        z1 = min(s.box.min[2] + max(2 * gap, 0.5 * s.box.size[2]), o.box.max[2])
        band = (p[:, 2] > z0) & (p[:, 2] <= z1)
        # Each side sector spans the subject's own width along the wall (not beyond, so the arms of
        # an armchair are not taken for a front and a back wall).
        lo, hi = self._probe(s, 0.0)
        for ax in (0, 1):
            other = 1 - ax
            side = band & (p[:, other] >= lo[other]) & (p[:, other] <= hi[other])
            if int((side & (p[:, ax] < s.box.min[ax])).sum()) < c.min_points:
                return False
            if int((side & (p[:, ax] > s.box.max[ax])).sum()) < c.min_points:
                return False
        return True

    # -- support rules (subject s, object o) --------------------------------------------------
    def _in(self, s: RelationObject, o: RelationObject) -> float | None:
        if s.box.volume >= o.box.volume:
            return None
        f = _contained(s, o)
        if f < self.config.min_contained:
            return None
        return f if self._roof(s, o) or self._walled(s, o) else None

    def _on(self, s: RelationObject, o: RelationObject) -> float | None:
        c = self.config
        fp = fraction(footprint_overlap(s.box, o.box), footprint_area(s.box))
        if fp < c.min_on_footprint:
            return None
        top_face = abs(s.box.min[2] - o.box.max[2]) <= c.rules.support_gap and s.box.center[2] > o.box.max[2]
        return min(fp, 1.0) if top_face or self._support(s, o) else None

    def decide(self, a: RelationObject, b: RelationObject) -> tuple[str, str, str, float] | None:
        """``(subject_id, predicate, object_id, score)`` for two objects, or ``None``."""
        small, large = (a, b) if subject_first(a.box, a.object_id, b.box, b.object_id) else (b, a)
        box = box_relation(small.box, large.box, self.config.rules)
        if box is not None and box.predicate == UNDER and not self._floor(small, large):
            return small.object_id, UNDER, large.object_id, box.strength
        for rule, pred in ((self._in, IN), (self._on, ON)):
            for s, o in ((small, large), (large, small)):
                score = rule(s, o)
                if score is not None:
                    return s.object_id, pred, o.object_id, score
        if box is not None:
            return small.object_id, box.predicate, large.object_id, box.strength
        return None

    def reason(self, pair, a, b, desc_a=None, desc_b=None) -> Relation | None:
        """The relation of a candidate pair, or ``None``."""
        d = self.decide(a, b)
        if d is None:
            return None
        subj, pred, obj, score = d
        conf = 0.5 + 0.4 * float(np.clip(score, 0.0, 1.0))
        desc = desc_a if subj == a.object_id else desc_b
        if desc is not None and any(n.object_id == obj and n.direction in _EXPECTED_DIRECTION[pred]
                                    for n in desc.neighbours):
            conf += self.config.evidence_bonus
        return Relation(subj, pred, obj, min(conf, 1.0), self.name)

    def refine(self, relations: list[Relation]) -> list[Relation]:
        """Scene-level clean-up after the pairwise decisions (``prune_indirect_support``)."""
        if not self.config.prune_indirect_support:
            return list(relations)
        support: dict[str, set[str]] = {}
        for r in relations:
            if r.predicate in (ON, IN):
                support.setdefault(r.subject, set()).add(r.object)

        def reaches(start: str, goal: str) -> bool:
            seen, stack = {start}, [start]
            while stack:
                for nxt in support.get(stack.pop(), ()):
                    if nxt == goal:
                        return True
                    if nxt not in seen:
                        seen.add(nxt)
                        stack.append(nxt)
            return False

        return [r for r in relations if not (
            r.predicate == ON and any(b != r.object and reaches(b, r.object) for b in support.get(r.subject, ())))]


# ---------------------------------------------------------------------------------------------
# LLM reasoner
# ---------------------------------------------------------------------------------------------
DEFINITIONS = {
    ON: "A rests on B's top surface (B supports A)",
    IN: "A is inside B (a bowl, a box, an open shelf or cabinet)",
    NEXT_TO: "A and B stand side by side on the same level, close together",
    ABOVE: "A is higher than B with horizontal overlap, not touching it",
    BELOW: "A is lower than B with horizontal overlap, not touching it",
    UNDER: "A is beneath B's underside (a box under a table), on the floor",
}
if set(DEFINITIONS) != set(PREDICATES):  # the prompt must explain exactly the shared vocabulary
    raise ImportError(f"reason.DEFINITIONS {sorted(DEFINITIONS)} do not match vocab {sorted(PREDICATES)}")

SYSTEM_PROMPT = (
    "You infer the spatial relationship between two objects of an indoor 3D scene graph. The world frame is in "
    "metres with z pointing up. Read 'subject <predicate> object'. The predicates are:\n"
    + "\n".join(f"- {p}: {d}" for p, d in DEFINITIONS.items())
    + "\n- none: no relation of this list holds.\n"
    'Answer with one JSON object only, no other text: {"subject": <id>, "predicate": <predicate>, '
    '"object": <id>}, where subject and object are the two ids given (in either order).\n'
    "Example: a mug whose bottom is at the height of a table's top, above the table, gives "
    '{"subject": "Mug|1", "predicate": "on", "object": "DiningTable|2"}.'
)


@dataclass(frozen=True)
class LLMReasonerConfig:
    """Settings of :class:`LLMReasoner`.

    Attributes:
        visual_context: include both structured visual descriptions in the prompt (``False`` is the
            paper's "w/o visual context" ablation: labels and geometry only).
        attach_images: also attach both objects' context crops as images (for a VLM reasoner such
            as Qwen3-VL; the paper feeds the text descriptions). Ignored without visual context.
        format_retries: a malformed answer is re-asked this many times, then recorded as a failure.
        decimals: rounding of the numbers in the prompt.
        confidence: confidence given to an LLM relation that states none.
        context_scale: scale of the attached context crops (paper: 2.5).
    """

    visual_context: bool = True
    attach_images: bool = False
    context_scale: float = 2.5
    format_retries: int = 1
    decimals: int = 2
    confidence: float = 1.0


def _vec(v: np.ndarray, n: int) -> str:
    return "[" + ", ".join(f"{x:.{n}f}" for x in v) + "]"


class LLMReasoner:
    """One chat request per candidate pair; the answer is parsed strictly.

    The answer must be the JSON object ``{"subject", "predicate", "object"}`` (optionally with a
    numeric ``confidence`` in [0, 1] and a string ``reason``), subject and object the pair's ids or
    labels as given (a label only when the two labels differ), the predicate from the vocabulary
    or ``none``. A malformed answer (bad JSON, unknown predicate, foreign object) is re-asked
    ``format_retries`` times with the error, then recorded in ``failures``; HTTP errors and
    timeouts are retried by the client and, when they persist (or the client's circuit breaker is
    open), recorded too, and the pair is decided by ``fallback`` instead: its relations carry the
    fallback's name as ``source`` and are counted in ``fallback_count``.

    Args:
        client: the chat client (its on-disk cache makes reruns free).
        config: prompt settings.
        fallback: the reasoner of the pairs the LLM could not be asked about (default: a
            :class:`GeometricReasoner`); ``None``: such pairs get no relation.
    """

    wants_descriptions = True
    _DEFAULT = object()

    def __init__(self, client: ChatClient, config: LLMReasonerConfig | None = None, fallback=_DEFAULT):
        self.client = client
        self.config = config or LLMReasonerConfig()
        self.failures: list[Failure] = []
        self.wants_descriptions = self.config.visual_context
        self.fallback = GeometricReasoner() if fallback is LLMReasoner._DEFAULT else fallback
        self.fallback_count = 0

    @property
    def name(self) -> str:
        return f"llm:{self.client.model}" + ("" if self.config.visual_context else ":no-context")

    def _object_block(self, tag: str, o: RelationObject, desc: ObjectDescription | None) -> str:
        n = self.config.decimals
        lines = [f"Object {tag}: id \"{o.object_id}\", label \"{o.label}\"",
                 f"  centre (x, y, z): {_vec(o.box.center, n)} m; extent (dx, dy, dz): {_vec(o.box.size, n)} m",
                 f"  bottom z: {o.box.min[2]:.{n}f} m; top z: {o.box.max[2]:.{n}f} m"]
        if self.config.visual_context:
            if desc is not None:
                lines.append(f"  visual description: {json.dumps(desc.structured(), ensure_ascii=False)}")
                lines.append(f"  appearance: {desc.object_text}")
            else:
                lines.append("  visual description: not available")
        return "\n".join(lines)

    def messages(self, pair: CandidatePair, a: RelationObject, b: RelationObject,
                 desc_a: ObjectDescription | None = None, desc_b: ObjectDescription | None = None) -> list[dict]:
        """The chat messages for one pair (object A = ``a``, object B = ``b``)."""
        n = self.config.decimals
        dz = a.box.center[2] - b.box.center[2]
        geo = [
            "Geometry of the pair:",
            f"  height difference (A centre z - B centre z): {dz:+.{n}f} m",
            f"  A bottom - B top: {a.box.min[2] - b.box.max[2]:+.{n}f} m; "
            f"B bottom - A top: {b.box.min[2] - a.box.max[2]:+.{n}f} m",
            f"  3D box IoU (boxes enlarged by a small margin): {pair.iou:.3f}",
            f"  point overlap: {pair.overlap:.3f} of the smaller object's points lie close to the other's points",
        ]
        ask = ("Which relation holds between A and B? Answer with the JSON object only; predicate one of "
               + ", ".join(f'"{p}"' for p in (*PREDICATES, NONE)) + ".")
        text = "\n".join([self._object_block("A", a, desc_a), self._object_block("B", b, desc_b), *geo, ask])
        content: str | list = text
        if self.config.visual_context and self.config.attach_images:
            parts = [text_part(text)]
            for tag, o in (("A", a), ("B", b)):
                if o.view is not None:
                    r0, r1, c0, c1 = context_box(mask_box(o.view.mask), self.config.context_scale, o.view.shape)
                    parts += [text_part(f"Context image of object {tag} ({o.label}):"),
                              image_part(o.view.rgb[r0:r1, c0:c1])]
            content = parts
        return [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": content}]

    def parse(self, text: str, a: RelationObject, b: RelationObject) -> tuple[str, str, str, float] | None:
        """``(subject_id, predicate, object_id, confidence)``, ``None`` for ``"none"``.

        Raises:
            AnswerError: naming what is wrong with the answer.
        """
        d = parse_json_answer(text, ("subject", "predicate", "object"), ("confidence", "reason"))
        if not isinstance(d["predicate"], str):
            raise AnswerError("predicate must be a string")
        try:
            pred = check_predicate(d["predicate"], allow_none=True)
        except ValueError as e:
            raise AnswerError(f"unknown predicate {d['predicate']!r}; allowed: {[*PREDICATES, NONE]}") from e
        if pred == NONE:
            return None
        names: dict[str, str] = {a.object_id: a.object_id, b.object_id: b.object_id}
        if a.label.lower() != b.label.lower():
            names.setdefault(a.label.lower(), a.object_id)
            names.setdefault(b.label.lower(), b.object_id)

        def resolve(key: str) -> str:
            v = d[key]
            if not isinstance(v, str):
                raise AnswerError(f"{key} must be a string")
            v = v.strip()
            hit = names.get(v) or names.get(v.lower())
            if hit is None:
                raise AnswerError(f"{key} {v!r} is neither {a.object_id!r} nor {b.object_id!r}")
            return hit

        s, o = resolve("subject"), resolve("object")
        if s == o:
            raise AnswerError("subject and object are the same object")
        conf = d.get("confidence", self.config.confidence)
        if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0.0 <= conf <= 1.0:
            raise AnswerError(f"confidence must be a number in [0, 1], got {conf!r}")
        return s, pred, o, float(conf)

    def reason(self, pair, a, b, desc_a=None, desc_b=None) -> Relation | None:
        """Ask the model about one pair; failures are recorded, not raised."""
        msgs = self.messages(pair, a, b, desc_a, desc_b)
        ids = (a.object_id, b.object_id)
        raw = ""
        for attempt in range(self.config.format_retries + 1):
            try:
                raw = self.client.chat(msgs).text
            except LLMError as e:
                via = f" (decided by {self.fallback.name})" if self.fallback is not None else ""
                self.failures.append(Failure("reason", ids, f"http: {e}{via}", raw))
                if self.fallback is None:
                    return None
                self.fallback_count += 1
                return self.fallback.reason(pair, a, b, desc_a, desc_b)
            try:
                parsed = self.parse(raw, a, b)
            except AnswerError as e:
                if attempt == self.config.format_retries:
                    self.failures.append(Failure("reason", ids, str(e), raw))
                    return None
                msgs = msgs + [{"role": "assistant", "content": raw},
                               {"role": "user", "content": f"That answer is invalid: {e}. Reply with the JSON "
                                                           "object only, using the ids and predicates given."}]
                continue
            if parsed is None:
                return None
            s, p, o, conf = parsed
            return Relation(s, p, o, conf, self.name)
        return None

    def refine(self, relations: list[Relation]) -> list[Relation]:
        """The fallback's clean-up, applied to the relations it decided only."""
        refine = getattr(self.fallback, "refine", None)
        name = getattr(self.fallback, "name", None)
        if not callable(refine) or not any(r.source == name for r in relations):
            return list(relations)
        keep = {id(r) for r in refine(relations)}
        return [r for r in relations if r.source != name or id(r) in keep]


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------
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
) -> tuple[list[Relation], RelationReport]:
    """Candidate pairs, visual descriptions and one relation per pair.

    Args:
        objects: the scene's objects (unique ids).
        reasoner: :class:`GeometricReasoner` (default) or :class:`LLMReasoner`.
        describer: ``RuleDescriber`` / ``VLMDescriber`` or ``None``; only objects of candidate pairs
            are described, and only when the reasoner wants descriptions.
        config: thresholds.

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
    pairs = candidate_pairs(objects, cfg.candidates)
    t1 = time.perf_counter()
    descs: dict[str, ObjectDescription] = {}
    use_desc = describer is not None and getattr(reasoner, "wants_descriptions", False)
    if use_desc:
        involved = sorted({k for p in pairs for k in (p.i, p.j)})
        descs = describer.describe_all([objects[k] for k in involved])
    t2 = time.perf_counter()
    rels: list[Relation] = []
    for p in pairs:
        a, b = objects[p.i], objects[p.j]
        r = reasoner.reason(p, a, b, descs.get(a.object_id), descs.get(b.object_id))
        if r is not None and r.confidence >= cfg.min_confidence:
            rels.append(r)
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
