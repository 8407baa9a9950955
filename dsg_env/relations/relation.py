"""The records the relation stage produces: relations (scene-graph edges) and failures."""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass

from dsg_env.graph.vocab import check_predicate

__all__ = ["AnswerError", "Failure", "Relation", "parse_json_answer"]


@dataclass(frozen=True)
class Relation:
    """A directed edge "subject <predicate> object".

    Attributes:
        subject: object id of the subject.
        predicate: a predicate of :mod:`dsg_env.graph.vocab` (never ``"none"``).
        object: object id of the object.
        confidence: in ``[0, 1]``.
        source: what produced it (``"geometric"``, ``"llm:<model>"``, ``"llm:<model>:no-context"``).
    """

    subject: str
    predicate: str
    object: str
    confidence: float
    source: str

    def __post_init__(self):
        object.__setattr__(self, "predicate", check_predicate(self.predicate))
        if self.subject == self.object:
            raise ValueError(f"a relation needs two different objects, got {self.subject!r} twice")
        if not 0.0 <= float(self.confidence) <= 1.0:
            raise ValueError(f"confidence must be in [0, 1], got {self.confidence}")
        object.__setattr__(self, "confidence", float(self.confidence))

    def triple(self) -> tuple[str, str, str]:
        return (self.subject, self.predicate, self.object)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Failure:
    """Something the relation stage could not do, and why.

    Attributes:
        stage: ``"describe"`` or ``"reason"``.
        ids: the object id(s) concerned.
        reason: a human-readable cause (``"malformed JSON: ..."``, ``"unknown predicate 'beside'"``,
            ``"http: HTTP 500 ..."``).
        raw: the last raw answer, when there was one.
    """

    stage: str
    ids: tuple[str, ...]
    reason: str
    raw: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ids"] = list(self.ids)
        return d


class AnswerError(ValueError):
    """An LLM answer that does not follow the required format."""


_FENCE = re.compile(r"^```(?:json|JSON)?\s*\n?(.*?)\n?```$", re.DOTALL)


def parse_json_answer(text: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
    """Parse an answer that must be exactly one JSON object with the given keys.

    The whole answer must be the object, optionally wrapped in one Markdown code fence; nothing else.

    Args:
        text: the raw answer.
        required: keys that must be present.
        optional: keys that may be present; any other key is an error.

    Raises:
        AnswerError: naming the problem.
    """
    s = str(text).strip()
    m = _FENCE.match(s)
    if m:
        s = m.group(1).strip()
    try:
        obj = json.loads(s)
    except json.JSONDecodeError as e:
        raise AnswerError(f"malformed JSON ({e.msg} at char {e.pos})") from e
    if not isinstance(obj, dict):
        raise AnswerError(f"the answer must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise AnswerError(f"missing key(s) {missing}")
    extra = sorted(set(obj) - set(required) - set(optional))
    if extra:
        raise AnswerError(f"unexpected key(s) {extra}")
    return obj
