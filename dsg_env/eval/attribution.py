"""Where a map's node F1 goes: every lost true positive and every false positive, with a cause.

``F1 = 2 TP / (#pred + #GT)`` (:mod:`dsg_env.eval.nodes`), so a map loses F1 in two ways: a final
ground-truth object that no prediction verifies (a *lost* true positive) and a prediction that
verifies nothing (a *false positive*). :func:`attribute_nodes` gives each one exactly one cause,
checked in the order listed, from the same boxes and label similarities the metric used:

Lost ground-truth objects (``lost``):

- ``culled_stable``: an unmoved object whose map instance change detection removed
  (``culled_ids``, e.g. traced through the oracle's source ids); no prediction is left for it.
- ``label``: some prediction overlaps it with IoU >= the threshold, but every such prediction
  fails the label similarity.
- ``box_large`` / ``box_small`` / ``box_offset``: the best same-label prediction overlaps it with
  0 < IoU < threshold and its box is over twice the object's volume / under half of it /
  about the right size but displaced. ``iou`` lists the best IoU of each.
- ``taken``: a same-label prediction passes both thresholds but the one-to-one assignment gave it to
  another object (one prediction spanning two objects: under-segmentation).
- ``never_created``: no same-label prediction overlaps it at all.

False positives (``fp``):

- ``duplicate``: a same-label prediction overlapping an object that another prediction verifies
  (a fragment of a matched object).
- ``ghost``: it matches a ``missing`` object's old box (a moved object's residual: MRR).
- ``mislocated``: it overlaps an unmatched object of the same label (its lost-TP twin above).
- ``mislabelled``: it overlaps some object with IoU >= the threshold, under another label.
- ``spurious``: it overlaps no ground-truth object of its label at all.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from dsg_env.eval.config import EvalConfig
from dsg_env.eval.nodes import (
    GTObject,
    LabelSim,
    NodeMetrics,
    PredObject,
    _iou,
    _label_matrix,
    default_label_similarity,
    predicted_boxes,
)
from dsg_env.graph.state import NodeState

__all__ = ["FP_CAUSES", "LOST_CAUSES", "NodeAttribution", "aggregate_attributions", "attribute_nodes"]

LOST_CAUSES: tuple[str, ...] = ("culled_stable", "label", "box_large", "box_small", "box_offset", "taken",
                                "never_created")
FP_CAUSES: tuple[str, ...] = ("duplicate", "ghost", "mislocated", "mislabelled", "spurious")
_EPS = 1e-9


@dataclass
class NodeAttribution:
    """One scene's causes (see the module docstring); ``iou`` holds the best IoU of each box cause."""

    lost: Counter = field(default_factory=Counter)
    fp: Counter = field(default_factory=Counter)
    iou: dict[str, list[float]] = field(default_factory=dict)
    lost_ids: dict[str, list] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"lost": {k: int(self.lost.get(k, 0)) for k in LOST_CAUSES},
                "fp": {k: int(self.fp.get(k, 0)) for k in FP_CAUSES},
                "iou": {k: [round(float(x), 3) for x in v] for k, v in self.iou.items()},
                "lost_ids": {k: [str(x) for x in v] for k, v in self.lost_ids.items()}}


def _volume(b) -> float:
    return float(np.prod(np.maximum(np.asarray(b.size, dtype=np.float64), 1e-6)))


def attribute_nodes(
    preds: Sequence[PredObject],
    gts: Sequence[GTObject],
    metrics: NodeMetrics,
    config: EvalConfig | None = None,
    label_sim: LabelSim | None = None,
    culled_ids: Iterable[Hashable] = (),
) -> NodeAttribution:
    """Attribute the F1 lost by ``metrics`` (the :func:`~dsg_env.eval.nodes.evaluate_nodes` result of
    the same ``preds`` and ``gts``) to causes; ``culled_ids``: ground-truth ids of stable objects whose
    map instance change detection culled."""
    cfg = config or EvalConfig()
    sim_fn = label_sim or default_label_similarity
    if metrics.boxes or not preds:  # the boxes evaluate_nodes cleaned: no second DBSCAN
        kept = [o for o in preds if o.id in metrics.boxes]
        boxes = [metrics.boxes[o.id] for o in kept]
    else:
        kept, boxes, _ = predicted_boxes(preds, cfg)
    final = [g for g in gts if g.state != NodeState.MISSING]
    out = NodeAttribution()
    tp_pred = {m.pred_id for m in metrics.matches}
    tp_gt = {m.gt_id for m in metrics.matches}
    ghost_pred = {m.pred_id for m in metrics.residuals}
    iou = _iou(boxes, [g.box for g in final])
    sim = _label_matrix(sim_fn, [o.label for o in kept], [g.label for g in final]) if kept and final \
        else np.zeros(iou.shape)
    same = sim >= cfg.label_sim_threshold - _EPS
    thr = cfg.iou_threshold - _EPS
    culled = set(culled_ids)

    for j, g in enumerate(final):
        if g.id in tp_gt:
            continue
        col, ok = iou[:, j], same[:, j]
        if g.id in culled and not (ok & (col > 0)).any():
            cause = "culled_stable"
        elif (ok & (col >= thr)).any():
            cause = "taken"
        elif ((col >= thr) & ~ok).any():
            cause = "label"
        elif (ok & (col > 0)).any():
            i = int(np.argmax(np.where(ok, col, -1.0)))
            r = _volume(boxes[i]) / _volume(g.box)
            cause = "box_large" if r > 2.0 else "box_small" if r < 0.5 else "box_offset"
            out.iou.setdefault(cause, []).append(float(col[i]))
        else:
            cause = "never_created"
        out.lost[cause] += 1
        out.lost_ids.setdefault(cause, []).append(g.id)

    for i, o in enumerate(kept):
        if o.id in tp_pred:
            continue
        row, ok = iou[i], same[i]
        matched_same = [j for j in range(len(final)) if ok[j] and row[j] > 0 and final[j].id in tp_gt]
        lost_same = [j for j in range(len(final)) if ok[j] and row[j] > 0 and final[j].id not in tp_gt]
        if o.id in ghost_pred:
            cause = "ghost"
        elif matched_same and not lost_same:
            cause = "duplicate"
        elif lost_same:
            cause = "mislocated"
        elif ((row >= thr) & ~ok).any():
            cause = "mislabelled"
        else:
            cause = "spurious"
        out.fp[cause] += 1
    return out


def aggregate_attributions(items: Sequence[NodeAttribution | dict]) -> dict:
    """Sum the counts of several scenes (dicts as :meth:`NodeAttribution.to_dict` writes them)."""
    lost, fp = Counter(), Counter()
    for a in items:
        d = a.to_dict() if isinstance(a, NodeAttribution) else a
        lost.update(d["lost"])
        fp.update(d["fp"])
    return {"lost": {k: int(lost.get(k, 0)) for k in LOST_CAUSES}, "fp": {k: int(fp.get(k, 0)) for k in FP_CAUSES}}
