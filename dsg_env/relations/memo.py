"""Relation results kept between calls, keyed by the content of the objects they were computed from.

A live scene graph is read every few steps (the env's ``graph_every``) while most of the map stands
still: :func:`~dsg_env.relations.reason.reason_relations` with a :class:`RelationMemo` verifies a
candidate pair, describes an object and reasons a pair again only when an object it reads changed
(its id, label, box, points or view). The keys hold every input of the cached step, so a call with a
memo returns what the same call without one returns (tested).

Only deterministic steps are kept: the candidate test, the offline describer's descriptions and a
reasoner that declares ``deterministic = True`` (the geometric one). An LLM reasoner or a VLM
describer answers from its client's own response cache instead.

Entries not used by the latest call are dropped at its end, so the memo holds one scene's worth.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np

from dsg_env.relations.objects import RelationObject

__all__ = ["RelationMemo", "object_key"]


def _update(h, a: np.ndarray | None) -> None:
    if a is None:
        h.update(b"-")
        return
    a = np.ascontiguousarray(a)
    h.update(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())


def object_key(o: RelationObject) -> bytes:
    """Digest of everything the relation stage reads from one object."""
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{o.object_id}\0{o.label}\0".encode())
    _update(h, np.asarray(o.box.min, dtype=np.float64))
    _update(h, np.asarray(o.box.max, dtype=np.float64))
    _update(h, o.points)
    v = o.view
    if v is not None:
        for a in (v.rgb, v.mask, v.labels_image):
            _update(h, a)
        h.update(repr((sorted(v.labels_by_id.items()), v.instance_id, v.frame_index)).encode())
    return h.digest()


class RelationMemo:
    """Cached candidate tests, descriptions and pair relations of the latest call (see the module doc).

    Attributes:
        hits, misses: lookups answered from the memo / computed, over its lifetime.
    """

    def __init__(self):
        self._entries: dict[Hashable, Any] = {}
        self._used: set[Hashable] = set()
        self._keys: dict[int, bytes] = {}
        self.hits = 0
        self.misses = 0

    def begin(self, objects) -> None:
        """Start a call on ``objects``: their content keys are computed once here."""
        self._used = set()
        self._keys = {id(o): object_key(o) for o in objects}

    def key_of(self, o: RelationObject) -> bytes:
        k = self._keys.get(id(o))
        return k if k is not None else object_key(o)

    def get(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        """The entry under ``key``, computed (and kept) when missing."""
        self._used.add(key)
        if key in self._entries:
            self.hits += 1
            return self._entries[key]
        self.misses += 1
        value = self._entries[key] = compute()
        return value

    def end(self) -> None:
        """Drop the entries the call did not use (objects that changed or left the scene)."""
        self._entries = {k: v for k, v in self._entries.items() if k in self._used}
        self._keys = {}

    def __len__(self) -> int:
        return len(self._entries)
