"""Candidate object pairs by geometric proximity (paper, Section "Spatial Relationship Reasoning").

"For every pair of objects, the 3D bounding-box IoU is computed. Object pairs with zero IoU are
discarded directly, while pairs with nonzero IoU are further verified using the point-cloud overlap
ratio computed through FAISS nearest-neighbor search. Pairs with insufficient overlap are removed."

The paper gives no thresholds; the defaults of :class:`CandidateConfig` are this project's:

- ``overlap_distance`` ``d = 0.05`` m: a point of one object "overlaps" the other when its nearest
  neighbour among the other's points is within ``d`` (5x the paper's 1 cm voxel size, so touching
  surfaces sampled at 1-2 cm and noisy map depth still count, and a book 3 cm from a lamp is near).
- ``box_margin = d / 2`` per side: boxes are enlarged before the IoU. Without a margin an object
  resting on a table never overlaps it (the mug's bottom face and the table's top face share a
  plane: zero intersection volume) and side-by-side objects never do either. With ``d / 2`` the
  IoU test is an exact pre-filter for the overlap test: two points closer than ``d`` differ by less
  than ``d`` along every axis, so the enlarged boxes intersect with positive volume; no pair that
  could pass the overlap test is lost.
- ``min_overlap = 0.05``: at least 5 % of the points of the smaller object (by box volume) must lie
  within ``d`` of the other object's points. A mug on a table scores ~0.3-0.5 (bottom face and lower
  sides), a book lying 3 cm from a lamp ~0.1; two objects whose boxes only graze score ~0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dsg_env.geometry import box_iou_matrix
from dsg_env.relations.memo import RelationMemo
from dsg_env.relations.objects import RelationObject

__all__ = ["CandidateConfig", "CandidatePair", "candidate_pairs", "overlap_ratio"]


@dataclass(frozen=True)
class CandidateConfig:
    """Thresholds of candidate-pair generation (see the module docstring for the reasoning).

    Attributes:
        overlap_distance: ``d`` in metres; a point overlaps the other object when its nearest
            neighbour there is within ``d``.
        box_margin: metres added on every side of both boxes before the IoU; ``None`` = ``d / 2``.
        min_iou: pairs with IoU (of the enlarged boxes) ``<= min_iou`` are discarded (paper: zero).
        min_overlap: pairs whose overlap ratio is below this are dropped.
        max_points: at most this many query points per object (a seeded random subset: the ratio
            is estimated on them), bounding the cost for dense map objects; ``None`` = all. The
            reference side is never subsampled (a sparse reference would miss neighbours); only its
            points within the query object's box grown by ``d`` are searched, which is exact.
        seed: seed of that subset (None: 0, or in a ``DSG`` the relations seed split from ``DSGConfig.seed``).
        faiss_threads: OpenMP threads FAISS uses during the call (the previous setting is restored
            afterwards); ``None`` leaves FAISS's setting alone. Each search is small (at most
            ``max_points`` queries against one object), so one thread is fastest: on a busy 2-core
            machine two threads made the whole call ~10x slower.
    """

    overlap_distance: float = 0.05
    box_margin: float | None = None
    min_iou: float = 0.0
    min_overlap: float = 0.05
    max_points: int | None = 2048
    seed: int | None = None
    faiss_threads: int | None = 1

    def __post_init__(self):
        if not self.overlap_distance > 0:
            raise ValueError(f"overlap_distance must be > 0, got {self.overlap_distance}")
        if self.box_margin is not None and self.box_margin < 0:
            raise ValueError(f"box_margin must be >= 0, got {self.box_margin}")
        if not 0.0 <= self.min_overlap <= 1.0:
            raise ValueError(f"min_overlap must be in [0, 1], got {self.min_overlap}")
        if self.max_points is not None and self.max_points < 1:
            raise ValueError(f"max_points must be >= 1 or None, got {self.max_points}")

    @property
    def margin(self) -> float:
        return self.overlap_distance / 2 if self.box_margin is None else float(self.box_margin)


@dataclass(frozen=True)
class CandidatePair:
    """A pair of objects worth reasoning about.

    Attributes:
        i, j: indices into the object list, ``i < j``.
        id_i, id_j: their object ids.
        iou: 3D IoU of the margin-enlarged boxes.
        overlap: fraction of the smaller object's points within ``d`` of the other's points.
        smaller: index (``i`` or ``j``) of the smaller object by box volume (whose points were tested).
    """

    i: int
    j: int
    id_i: str
    id_j: str
    iou: float
    overlap: float
    smaller: int


def _faiss():
    try:
        import faiss
    except ImportError as e:  # pragma: no cover - faiss-cpu is a dependency
        raise ImportError("candidate pairs need FAISS: pip install faiss-cpu") from e
    return faiss


def overlap_ratio(points_a: np.ndarray, points_b: np.ndarray, distance: float, index_b=None) -> float:
    """Fraction of ``points_a`` whose nearest neighbour in ``points_b`` is within ``distance``.

    Args:
        points_a: ``[Na, 3]`` query points.
        points_b: ``[Nb, 3]`` reference points.
        distance: metres.
        index_b: an optional prebuilt ``faiss.IndexFlatL2`` over ``points_b`` (float32).

    Returns:
        The ratio in ``[0, 1]`` (0 when either set is empty).
    """
    a = np.ascontiguousarray(points_a, dtype=np.float32).reshape(-1, 3)
    if len(a) == 0:
        return 0.0
    if index_b is None:
        b = np.ascontiguousarray(points_b, dtype=np.float32).reshape(-1, 3)
        if len(b) == 0:
            return 0.0
        index_b = _faiss().IndexFlatL2(3)
        index_b.add(b)
    if index_b.ntotal == 0:
        return 0.0
    D, _ = index_b.search(a, 1)  # squared L2 distances
    return float(np.mean(D[:, 0] <= distance * distance))


def _subsample(points: np.ndarray, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    if max_points is None or len(points) <= max_points:
        return points
    return points[np.sort(rng.choice(len(points), size=max_points, replace=False))]


def candidate_pairs(
    objects: Sequence[RelationObject], config: CandidateConfig | None = None, memo: RelationMemo | None = None
) -> list[CandidatePair]:
    """Candidate pairs: nonzero IoU of the enlarged boxes, then the FAISS overlap ratio.

    Args:
        objects: the scene's objects.
        config: thresholds (defaults in :class:`CandidateConfig`).
        memo: overlap tests of pairs whose objects did not change since its last call are reused
            (:mod:`dsg_env.relations.memo`; the key holds both objects and their indices, which seed
            the query subset).

    Returns:
        Pairs sorted by ``(i, j)`` that pass both tests.
    """
    cfg = config or CandidateConfig()
    n = len(objects)
    if n < 2:
        return []
    m = cfg.margin
    mins = np.stack([o.box.min for o in objects]) - m
    maxs = np.stack([o.box.max for o in objects]) + m
    iou = box_iou_matrix(mins, maxs, mins, maxs)
    ii, jj = np.nonzero(np.triu(iou > cfg.min_iou, k=1))
    if len(ii) == 0:
        return []
    faiss = _faiss()
    volumes = np.array([o.box.volume for o in objects])
    queries: dict[int, np.ndarray] = {}
    d = cfg.overlap_distance

    def queries_of(k: int) -> np.ndarray:
        if k not in queries:
            rng = np.random.default_rng([0 if cfg.seed is None else cfg.seed, k])
            queries[k] = np.ascontiguousarray(_subsample(objects[k].points, cfg.max_points, rng), dtype=np.float32)
        return queries[k]

    def verify(i: int, j: int) -> CandidatePair | None:
        # The smaller object by box volume is the one whose points are tested (ties: fewer points).
        key_i, key_j = (volumes[i], len(objects[i].points)), (volumes[j], len(objects[j].points))
        small, large = (i, j) if key_i <= key_j else (j, i)
        q = queries_of(small)
        # Only query points inside the large box grown by d can have a neighbour within d, and only
        # reference points inside the small box grown by d can be one: both cuts are exact.
        bl, bs = objects[large].box, objects[small].box
        near = np.all((q >= bl.min - d) & (q <= bl.max + d), axis=1)
        if not near.any():
            return None
        ref = objects[large].points
        ref = ref[np.all((ref >= bs.min - d) & (ref <= bs.max + d), axis=1)]
        if len(ref) == 0:
            return None
        index = faiss.IndexFlatL2(3)
        index.add(np.ascontiguousarray(ref, dtype=np.float32))
        ratio = overlap_ratio(q[near], None, d, index) * int(near.sum()) / len(q)
        if ratio < cfg.min_overlap or ratio <= 0.0:
            return None
        return CandidatePair(i, j, objects[i].object_id, objects[j].object_id, float(iou[i, j]), ratio, small)

    out: list[CandidatePair] = []
    prev_threads = faiss.omp_get_max_threads()
    if cfg.faiss_threads is not None:
        faiss.omp_set_num_threads(int(cfg.faiss_threads))
    try:
        tag = repr(cfg)
        for i, j in zip(ii.tolist(), jj.tolist()):
            if memo is None:
                pair = verify(i, j)
            else:
                key = ("candidate", tag, i, j, memo.key_of(objects[i]), memo.key_of(objects[j]))
                pair = memo.get(key, lambda i=i, j=j: verify(i, j))
            if pair is not None:
                out.append(pair)
    finally:
        if cfg.faiss_threads is not None:
            faiss.omp_set_num_threads(prev_threads)
    return out
