"""Merging duplicate fragments of one object (ConceptGraphs' periodic merge, on the node supports).

Association decides one detection at a time; when it fails (a view of an object that the map
renders poorly, a partial first view), the object is created a second time and the map keeps two
fragments of it. ConceptGraphs repairs this by merging objects whose point clouds overlap and whose
semantics agree; this module does the same on the objects' supports (the back-projected detection
points, :attr:`dsg_env.mapping.objects.MapObject.support`):

- two objects are a pair when their features' cosine similarity is at least
  ``MergeConfig.semantic`` and the *overlap ratio* -- the fraction of the smaller support's points
  that have a point of the other support within ``MergeConfig.radius`` (ConceptGraphs' overlap, with
  a KD-tree) -- is at least ``MergeConfig.overlap``;
- with ``MergeConfig.distinct_codetected`` (off: measured neutral), never two objects that were each
  associated a detection of one keyframe (association already told them apart);
- pairs are merged greedily, most overlapping first, each into the older object (an earlier stage,
  then more observations), so a stage-2 fragment of a stable object joins it instead of appearing.

A departure from the DSG paper (whose association has no merge step), measured on Dyn-THOR: see
``MergeConfig``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

from dsg_env.mapping.config import MergeConfig
from dsg_env.mapping.objects import MapObject

__all__ = ["merge_pairs", "overlap_ratio"]


def overlap_ratio(points_a: np.ndarray, points_b: np.ndarray, radius: float,
                  trees: tuple[cKDTree | None, cKDTree | None] = (None, None)) -> float:
    """Fraction of the smaller cloud's points with a point of the other within ``radius`` (0 if either is empty)."""
    if len(points_a) == 0 or len(points_b) == 0:
        return 0.0
    small, tree = (points_a, trees[1]) if len(points_a) <= len(points_b) else (points_b, trees[0])
    other = points_b if small is points_a else points_a
    tree = tree if tree is not None else cKDTree(other)
    d, _ = tree.query(small, k=1, distance_upper_bound=radius)
    return float(np.isfinite(d).mean())


def merge_pairs(objects: Mapping[int, MapObject], config: MergeConfig) -> list[tuple[int, int]]:
    """``(keep, drop)`` pairs to merge, in order; every dropped id appears once and is never kept after."""
    ids = [o for o, ob in objects.items() if ob.support is not None and len(ob.support)]
    if len(ids) < 2:
        return []
    lo = np.stack([objects[o].support.points.min(axis=0) for o in ids])
    hi = np.stack([objects[o].support.points.max(axis=0) for o in ids])
    feats = np.stack([objects[o].feature for o in ids]).astype(np.float64)
    feats /= np.maximum(np.linalg.norm(feats, axis=1, keepdims=True), 1e-12)
    sim = feats @ feats.T
    r_ = config.radius
    touch = np.all((lo[:, None] <= hi[None] + r_) & (lo[None] <= hi[:, None] + r_), axis=-1)
    trees: dict[int, cKDTree] = {}
    cands = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            if not touch[a, b] or sim[a, b] < config.semantic:
                continue
            if config.distinct_codetected and objects[ids[a]].seen_in & objects[ids[b]].seen_in:
                continue  # two detections of one keyframe: two objects
            pa, pb = objects[ids[a]].support.points, objects[ids[b]].support.points
            ta = trees.setdefault(a, cKDTree(pa))
            tb = trees.setdefault(b, cKDTree(pb))
            r = overlap_ratio(pa, pb, r_, (ta, tb))
            if r >= config.overlap:
                cands.append((r, ids[a], ids[b]))
    out: list[tuple[int, int]] = []
    gone: set[int] = set()
    seen = {o: set(objects[o].seen_in) for o in ids}  # grows as this pass merges
    for _, a, b in sorted(cands, key=lambda t: (-t[0], t[1], t[2])):
        if a in gone or b in gone or (config.distinct_codetected and seen[a] & seen[b]):
            continue
        oa, ob = objects[a], objects[b]
        keep, drop = (a, b) if (oa.stage_created, -oa.n_obs, a) <= (ob.stage_created, -ob.n_obs, b) else (b, a)
        out.append((keep, drop))
        gone.add(drop)
        seen[keep] |= seen[drop]
    return out
