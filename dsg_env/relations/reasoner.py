"""The reasoner protocol: what :func:`dsg_env.relations.reason.reason_relations` needs from a
reasoner that decides one relation (or none) per candidate pair."""

from __future__ import annotations

from typing import Protocol

from dsg_env.relations.candidates import CandidatePair
from dsg_env.relations.describe import ObjectDescription
from dsg_env.relations.objects import RelationObject
from dsg_env.relations.relation import Failure, Relation

__all__ = ["Reasoner"]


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
