"""The ``oracle-map`` ceiling: what a perfect map scores on the same inputs a method gets.

Every detection of every keyframe (the run's perception, at the map's resolution and stride) is
back-projected to world points (:func:`dsg_env.geometry.backproject`, pixel centres at +0.5) and
associated *perfectly*, by the ground-truth object id the oracle records as ``source_id``. A moved
object keeps only the points of the stages after its relocation (its old instance is dropped, as a
perfect change detector would), detections without a source id (spurious blobs) are dropped, a
node's label is its detections' top-scored label, and its points follow the map's own node rule
(:class:`dsg_env.mapping.support.Support`: voxels, multi-view votes). The node points then go through the same
evaluation as every method's, so the node F1 of this map is the ceiling of any map built from
these detections: it is printed beside Table I as an upper bound, never as one of the paper's rows.
"""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np

from dsg_env.data.dynthor import DynThorSequence
from dsg_env.geometry import aabb_from_points
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState
from dsg_env.mapping.config import MapConfig
from dsg_env.mapping.keyframes import resize_frame, resize_mask
from dsg_env.mapping.support import Support, detection_points
from dsg_env.perception import make_detector

__all__ = ["CEILING_METHODS", "ORACLE_MAP", "oracle_map"]

ORACLE_MAP = "oracle-map"
CEILING_METHODS: tuple[str, ...] = (ORACLE_MAP,)


def oracle_map(seq: DynThorSequence, perception: str = "oracle", stride: int = 1, width: int = 160,
               height: int = 120, detector=None,
               map_config: MapConfig | None = None) -> tuple[SceneGraph, dict[str, np.ndarray], int]:
    """The perfect-association map of ``seq`` after its last stage.

    Returns:
        ``(graph, points, keyframes)``: one node per ground-truth object with detections (node id =
        the object id), its world points, and the number of keyframes read.
    """
    det = detector if detector is not None else make_detector(perception)
    mc = map_config or MapConfig()
    last = len(seq.stages) - 1  # Dyn-THOR relocates objects between the stages: before the last one
    moved_at = {r["objectId"]: last for r in seq.relocations}
    pts: dict[str, list[tuple[int, np.ndarray]]] = defaultdict(list)  # object id -> (stage, points) per view
    votes: dict[str, Counter] = defaultdict(Counter)
    n = 0
    for k, stage in enumerate(seq.stages):
        for frame in seq.frames(stage, stride=stride):
            n += 1
            dets = det.detect(frame)
            f = resize_frame(frame, width, height)
            for d in dets:
                if not d.source_id:
                    continue
                p = detection_points(f, resize_mask(d.mask, width, height), mc)  # as the map's supports
                if len(p):
                    pts[str(d.source_id)].append((k, p))
                    votes[str(d.source_id)][d.label] += float(d.score)
    g = SceneGraph(name=f"{ORACLE_MAP}:{seq.name}", meta={"method": ORACLE_MAP, "perception": perception})
    points: dict[str, np.ndarray] = {}
    for oid in sorted(votes):
        first = moved_at.get(oid, 0)  # a moved object: only what was seen after its relocation
        chunks = [c for k, c in pts[oid] if k >= first]
        if not chunks:
            continue
        sup = Support.for_map(mc)
        for c in chunks:
            sup.add(c)
        p = sup.node_points(mc.support_min_votes, mc.support_vote_after, len(chunks))
        points[oid] = p
        g.add_node(oid, votes[oid].most_common(1)[0][0], state=NodeState.STABLE, box=aabb_from_points(p))
    return g, points, n
