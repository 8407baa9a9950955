"""Edge-level metrics: PE, Evaluable, Coarse and Fine Matches (paper, "Edge-Level Evaluation", Table III).

For one scene, given the predicted relation triples over the method's node ids, the ground-truth
triples over ground-truth ids and the node matching of :func:`dsg_env.eval.nodes.evaluate_nodes`
(verified matches only, ``pred_id -> gt_id``):

- **PE** (predicted edges): distinct predicted triples. Predicates are normalised with
  ``dsg_env.graph.vocab.check_predicate``; ``"none"`` means "no relation" and is not an edge; a
  symmetric predicate (``next to``) is one edge whichever way it is written, so ``(a, next to, b)``
  and ``(b, next to, a)`` count once.
- **Evaluable**: predicted edges whose two endpoints are both matched to ground-truth objects.
- **Coarse Match** (CM): an evaluable edge whose matched pair has *some* ground-truth relation, in
  either direction.
- **Fine Match** (FM): a coarse match whose subject, predicate and object agree with a
  ground-truth triple, direction included. Symmetric predicates match either direction. With
  ``EvalConfig.match_inverse_predicates`` (default on) an inverse pair is the same relation:
  ``(a, above, b)`` matches a ground-truth ``(b, below, a)`` (the vocabulary's ``INVERSE``).
- **Coarse-match rate** = CM / Evaluable (the paper's "coarse-level matching rate", 43 % for DSG).

Several predicted edges may fall on the same ground-truth pair; each is counted (the metrics
count predicted edges, as PE does). Table III reports the per-scene mean of each count
(:func:`aggregate_edges`); its rate is the ratio of those means, i.e. total CM / total Evaluable,
which reproduces the paper's 1.8 / 4.2 = 43 %.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dsg_env.eval.config import EvalConfig
from dsg_env.graph.vocab import INVERSE, NONE, SYMMETRIC, check_predicate

__all__ = ["EdgeMetrics", "Triple", "aggregate_edges", "canonical_triples", "evaluate_edges"]

Triple = tuple[Hashable, str, Hashable]
_COUNTS = ("pe", "evaluable", "coarse", "fine")


def _sort_key(x: Hashable) -> tuple[str, str]:
    return (type(x).__name__, repr(x))


def canonical_triples(triples: Iterable[Sequence], what: str = "predicted") -> list[Triple]:
    """Normalise predicates, drop ``"none"``, orient symmetric ones canonically, de-duplicate.

    Args:
        triples: ``(subject_id, predicate, object_id)`` items.
        what: name used in error messages.

    Returns:
        distinct triples in first-seen order.

    Raises:
        ValueError: for a malformed item, an unknown predicate, or a self-relation.
    """
    out: list[Triple] = []
    seen: set = set()
    for t in triples:
        if len(t) != 3:
            raise ValueError(f"{what} relation {t!r} is not a (subject, predicate, object) triple")
        s, p, o = t
        try:
            p = check_predicate(p, allow_none=True)
        except ValueError as e:
            raise ValueError(f"{what} relation {tuple(t)!r}: {e}") from e
        if p == NONE:
            continue
        if s == o:
            raise ValueError(f"{what} relation {tuple(t)!r} relates an object to itself")
        if p in SYMMETRIC and _sort_key(o) < _sort_key(s):
            s, o = o, s
        key = (s, p, o)
        if key not in seen:
            seen.add(key)
            out.append(key)
    return out


@dataclass
class EdgeMetrics:
    """Edge metrics of one scene.

    Attributes:
        pe: predicted edges (distinct, after normalisation).
        evaluable: edges with both endpoints matched.
        coarse: evaluable edges whose ground-truth pair is related (either direction).
        fine: coarse matches with the same subject, predicate and object.
        n_gt: distinct ground-truth edges (for reference).
        outcomes: per predicted edge, ``(subject, predicate, object, outcome)`` with outcome in
            ``"unmatched"``, ``"evaluable"``, ``"coarse"``, ``"fine"`` (the best it reached).
    """

    pe: int
    evaluable: int
    coarse: int
    fine: int
    n_gt: int = 0
    outcomes: list[tuple] = field(default_factory=list)

    @property
    def coarse_rate(self) -> float:
        """CM / Evaluable; nan without evaluable edges."""
        return self.coarse / self.evaluable if self.evaluable else math.nan

    @property
    def fine_rate(self) -> float:
        """FM / Evaluable; nan without evaluable edges."""
        return self.fine / self.evaluable if self.evaluable else math.nan

    def to_dict(self, details: bool = True) -> dict:
        d = {"pe": self.pe, "evaluable": self.evaluable, "coarse": self.coarse, "fine": self.fine,
             "n_gt": self.n_gt, "coarse_rate": self.coarse_rate, "fine_rate": self.fine_rate}
        if details:
            d["outcomes"] = [[_jsonable(s), p, _jsonable(o), r] for s, p, o, r in self.outcomes]
        return d


def evaluate_edges(
    pred_triples: Iterable[Sequence],
    gt_triples: Iterable[Sequence],
    matching,
    config: EvalConfig | None = None,
) -> EdgeMetrics:
    """PE, Evaluable, CM and FM of one scene.

    Args:
        pred_triples: ``(subject_id, predicate, object_id)`` over predicted node ids.
        gt_triples: the same over ground-truth ids (the final stage's relations).
        matching: ``pred_id -> gt_id`` mapping, or a :class:`dsg_env.eval.nodes.NodeMetrics`
            (its verified matches).
        config: only ``match_inverse_predicates`` is used; ``EvalConfig()`` when None.

    Returns:
        :class:`EdgeMetrics`.
    """
    cfg = config or EvalConfig()
    if hasattr(matching, "pred_to_gt"):
        matching = matching.pred_to_gt
    if not isinstance(matching, Mapping):
        raise ValueError(f"matching must be a pred_id -> gt_id mapping or NodeMetrics, got {type(matching).__name__}")
    if len(set(matching.values())) != len(matching):
        raise ValueError("matching is not one-to-one: two predicted nodes map to the same ground-truth node")
    preds = canonical_triples(pred_triples, "predicted")
    gts = canonical_triples(gt_triples, "ground-truth")
    gt_set = set(gts)
    related = {frozenset((s, o)) for s, _, o in gts}

    def fine(s, p, o) -> bool:
        if (s, p, o) in gt_set:
            return True
        if p in SYMMETRIC:
            return (o, p, s) in gt_set
        if cfg.match_inverse_predicates and p in INVERSE:
            return (o, INVERSE[p], s) in gt_set
        return False

    outcomes = []
    n_eval = n_coarse = n_fine = 0
    for s, p, o in preds:
        if s not in matching or o not in matching:
            outcomes.append((s, p, o, "unmatched"))
            continue
        n_eval += 1
        gs, go = matching[s], matching[o]
        if frozenset((gs, go)) not in related:
            outcomes.append((s, p, o, "evaluable"))
            continue
        n_coarse += 1
        if fine(gs, p, go):
            n_fine += 1
            outcomes.append((s, p, o, "fine"))
        else:
            outcomes.append((s, p, o, "coarse"))
    return EdgeMetrics(pe=len(preds), evaluable=n_eval, coarse=n_coarse, fine=n_fine, n_gt=len(gts),
                       outcomes=outcomes)


def aggregate_edges(scenes: Sequence[EdgeMetrics | Mapping]) -> dict:
    """Table III pooling: per-scene means of PE, Evaluable, CM, FM; rates = total CM (FM) / total Evaluable.

    Args:
        scenes: :class:`EdgeMetrics` or their ``to_dict()``.

    Returns:
        dict with ``pe``, ``evaluable``, ``coarse``, ``fine`` (means per scene), ``coarse_rate``,
        ``fine_rate``, the totals as ``total_<name>`` and ``n_scenes``.
    """
    rows = []
    for s in scenes:
        d = s.to_dict(details=False) if isinstance(s, EdgeMetrics) else dict(s)
        lack = [k for k in _COUNTS if k not in d]
        if lack:
            raise ValueError(f"edge metrics dict lacks {lack}")
        rows.append([int(d[k]) for k in _COUNTS])
    a = np.asarray(rows, dtype=np.float64).reshape(-1, len(_COUNTS))
    tot = a.sum(axis=0)
    out: dict = {"n_scenes": len(rows)}
    for k, t, m in zip(_COUNTS, tot, a.mean(axis=0) if len(rows) else [math.nan] * len(_COUNTS)):
        out[k] = float(m)
        out[f"total_{k}"] = int(t)
    out["coarse_rate"] = float(tot[2] / tot[1]) if tot[1] > 0 else math.nan
    out["fine_rate"] = float(tot[3] / tot[1]) if tot[1] > 0 else math.nan
    return out


def _jsonable(x):
    return x if isinstance(x, (str, int, float, bool)) or x is None else str(x)
