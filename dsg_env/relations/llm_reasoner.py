"""The LLM reasoner, the paper's method: one chat request per candidate pair through an
OpenAI-compatible API, with geometry, labels and (unless ``visual_context=False``, the paper's
"w/o visual context") the visual descriptions; the answer is parsed strictly.

"For each candidate pair, the 3D geometric information, semantic labels, and multi-granularity
visual descriptions are jointly provided to the LLM ... The LLM combines geometric cues, including
relative position, height difference, and spatial overlap, with the visual context."
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from dsg_env.graph.vocab import ABOVE, BELOW, IN, NEXT_TO, NONE, ON, PREDICATES, UNDER, check_predicate
from dsg_env.relations.candidates import CandidatePair
from dsg_env.relations.describe import ObjectDescription, context_box, mask_box
from dsg_env.relations.geometric import GeometricReasoner
from dsg_env.relations.llm_client import ChatClient, LLMError, image_part, text_part
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.relation import AnswerError, Failure, Relation, parse_json_answer

__all__ = ["DEFINITIONS", "SYSTEM_PROMPT", "LLMReasoner", "LLMReasonerConfig"]


DEFINITIONS = {
    ON: "A rests on B's top surface (B supports A)",
    IN: "A is inside B (a bowl, a box, an open shelf or cabinet)",
    NEXT_TO: "A and B stand side by side on the same level, close together",
    ABOVE: "A is higher than B with horizontal overlap, not touching it",
    BELOW: "A is lower than B with horizontal overlap, not touching it",
    UNDER: "A is beneath B's underside (a box under a table), on the floor",
}
if set(DEFINITIONS) != set(PREDICATES):  # the prompt must explain exactly the shared vocabulary
    raise ImportError(f"llm_reasoner.DEFINITIONS {sorted(DEFINITIONS)} do not match vocab {sorted(PREDICATES)}")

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
