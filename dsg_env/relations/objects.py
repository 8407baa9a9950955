"""The objects that relation reasoning works on, and how to build them from observations.

A :class:`RelationObject` is what the relation stage needs to know about one scene-graph node:
its identity and label, its 3D points and box in the world frame (z up), and optionally its best
image observation (:class:`View`) for the visual descriptions. The paper (Section "Spatial
Relationship Reasoning") takes, for each object, "the observation in which the object occupies the
largest image region"; :func:`select_best_views` does exactly that over a set of instance-labelled
images (ground truth from the simulator, or renders of the semantic map).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dsg_env.geometry import AABB, aabb_from_points

__all__ = [
    "Observation",
    "RelationObject",
    "View",
    "build_relation_objects",
    "label_from_object_id",
    "objects_from_simulator",
    "select_best_views",
]


def label_from_object_id(object_id: str) -> str:
    """The type part of an AI2-THOR style id: ``"Mug|+0.10|+0.90|+1.20" -> "Mug"``."""
    return str(object_id).split("|", 1)[0]


@dataclass(eq=False)
class View:
    """One image observation of an object.

    Attributes:
        rgb: ``[H, W, 3]`` uint8 image.
        mask: ``[H, W]`` bool mask of this object in ``rgb``.
        labels_image: optional ``[H, W]`` int32 instance image of the whole view (0 = nothing), so the
            surroundings of the object can be read from the crop (ground truth or a map render).
        labels_by_id: ``{instance id -> (object_id, label)}`` for the ids of ``labels_image``.
        instance_id: this object's id in ``labels_image`` (so it can be excluded from its context),
            or ``None`` when unknown.
        frame_index: index of the frame the view comes from (for reports), ``-1`` when unknown.
    """

    rgb: np.ndarray
    mask: np.ndarray
    labels_image: np.ndarray | None = None
    labels_by_id: dict[int, tuple[str, str]] = field(default_factory=dict)
    instance_id: int | None = None
    frame_index: int = -1

    def __post_init__(self):
        self.rgb = np.asarray(self.rgb)
        self.mask = np.asarray(self.mask)
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"View.rgb must be [H, W, 3] uint8, got {self.rgb.shape} {self.rgb.dtype}")
        H, W = self.rgb.shape[:2]
        if self.mask.shape != (H, W):
            raise ValueError(f"View.mask shape {self.mask.shape} does not match rgb {(H, W)}")
        if self.mask.dtype != bool:
            self.mask = self.mask.astype(bool)
        if not self.mask.any():
            raise ValueError("View.mask is empty: the object is not visible in this view")
        if self.labels_image is not None:
            self.labels_image = np.asarray(self.labels_image)
            if self.labels_image.shape != (H, W):
                raise ValueError(
                    f"View.labels_image shape {self.labels_image.shape} does not match rgb {(H, W)}"
                )
            if not np.issubdtype(self.labels_image.dtype, np.integer):
                raise ValueError(f"View.labels_image must be integer ids, got dtype {self.labels_image.dtype}")

    @property
    def area(self) -> int:
        """Number of pixels the object covers."""
        return int(self.mask.sum())

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.rgb.shape[0]), int(self.rgb.shape[1])


@dataclass(eq=False)
class RelationObject:
    """One object as the relation stage sees it.

    Attributes:
        object_id: stable id (AI2-THOR style ``Type|+x.xx|+y.yy|+z.zz`` or a map id).
        label: semantic class (``"Mug"``, ``"DiningTable"``...).
        points: ``[N, 3]`` float64 world points (metres, z up), N >= 1.
        box: the object's axis-aligned box (``aabb_from_points(points)`` when built with
            :meth:`from_points`; ground-truth boxes may be given instead).
        view: the best image observation, or ``None`` when the object was never seen in an image.
    """

    object_id: str
    label: str
    points: np.ndarray
    box: AABB
    view: View | None = None

    def __post_init__(self):
        if not isinstance(self.object_id, str) or not self.object_id:
            raise ValueError(f"RelationObject.object_id must be a non-empty string, got {self.object_id!r}")
        if not isinstance(self.label, str) or not self.label:
            raise ValueError(f"RelationObject {self.object_id}: label must be a non-empty string")
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"RelationObject {self.object_id}: points must be [N, 3], got shape {p.shape}")
        if len(p) == 0:
            raise ValueError(f"RelationObject {self.object_id}: points are empty")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"RelationObject {self.object_id}: points contain NaN or inf")
        self.points = p
        if not isinstance(self.box, AABB):
            raise ValueError(f"RelationObject {self.object_id}: box must be a dsg_env.geometry.AABB")

    @classmethod
    def from_points(cls, object_id: str, label: str, points: np.ndarray, view: View | None = None):
        """Build with the tight box of ``points`` (``[N, 3]``)."""
        return cls(object_id, label, np.asarray(points, dtype=np.float64), aabb_from_points(points), view)


@dataclass(eq=False)
class Observation:
    """An instance-labelled image: what :func:`select_best_views` chooses from.

    Attributes:
        rgb: ``[H, W, 3]`` uint8.
        instance: ``[H, W]`` int instance ids (0 = none).
        id_map: ``{instance id -> object_id}``.
        index: frame index (reported in the chosen :class:`View`).
    """

    rgb: np.ndarray
    instance: np.ndarray
    id_map: dict[int, str]
    index: int = -1


def _as_observation(obs: Any, k: int) -> Observation:
    """Accept an :class:`Observation`, a ``(rgb, instance, id_map)`` tuple or a ``geometry.Frame``."""
    if isinstance(obs, Observation):
        return obs
    if isinstance(obs, (tuple, list)) and len(obs) == 3:
        return Observation(obs[0], obs[1], dict(obs[2]), k)
    if hasattr(obs, "rgb") and hasattr(obs, "instance") and hasattr(obs, "instance_ids"):
        if obs.instance is None:
            raise ValueError(f"observation {k}: the frame has no instance image")
        return Observation(obs.rgb, obs.instance, dict(obs.instance_ids), int(getattr(obs, "index", k)))
    raise ValueError(
        f"observation {k}: expected Observation, (rgb, instance, id_map) or a Frame, got {type(obs).__name__}"
    )


def select_best_views(
    observations: Iterable[Any],
    labels: Mapping[str, str] | None = None,
    object_ids: Iterable[str] | None = None,
    min_pixels: int = 1,
) -> dict[str, View]:
    """For each object, the observation where it covers the largest image area (paper, Sec. III-C).

    Args:
        observations: :class:`Observation` s, ``(rgb [H,W,3] uint8, instance [H,W] int, id_map
            {int -> object_id})`` tuples, or ``geometry.Frame`` s with an instance image.
        labels: ``{object_id -> label}`` used to name the objects of the context; ids not in it are
            named by :func:`label_from_object_id`.
        object_ids: restrict to these objects (default: every object seen).
        min_pixels: an object must cover at least this many pixels to get a view.

    Returns:
        ``{object_id -> View}`` whose ``labels_image`` is the chosen observation's instance image.
        Ties keep the earliest observation.
    """
    labels = dict(labels or {})
    wanted = None if object_ids is None else set(object_ids)
    best: dict[str, tuple[int, Observation, int]] = {}  # oid -> (area, obs, instance id)
    for k, raw in enumerate(observations):
        obs = _as_observation(raw, k)
        inst = np.asarray(obs.instance)
        if inst.shape != np.asarray(obs.rgb).shape[:2]:
            raise ValueError(
                f"observation {k}: instance shape {inst.shape} does not match rgb {np.asarray(obs.rgb).shape[:2]}"
            )
        if inst.size == 0:
            continue
        if inst.min() < 0:
            raise ValueError(f"observation {k}: instance ids must be >= 0")
        counts = np.bincount(inst.ravel().astype(np.int64))
        for iid, oid in obs.id_map.items():
            iid = int(iid)
            if iid <= 0 or iid >= len(counts) or (wanted is not None and oid not in wanted):
                continue
            area = int(counts[iid])
            if area >= min_pixels and area > best.get(oid, (0, None, 0))[0]:
                best[oid] = (area, obs, iid)
    views: dict[str, View] = {}
    for oid, (_area, obs, iid) in best.items():
        inst = np.asarray(obs.instance).astype(np.int32, copy=False)
        names = {int(i): (o, labels.get(o, label_from_object_id(o))) for i, o in obs.id_map.items()}
        views[oid] = View(np.asarray(obs.rgb), inst == iid, inst, names, instance_id=iid, frame_index=obs.index)
    return views


def build_relation_objects(
    specs: Iterable[tuple[str, str, np.ndarray]],
    observations: Sequence[Any] = (),
    boxes: Mapping[str, AABB] | None = None,
    min_pixels: int = 1,
) -> list[RelationObject]:
    """Relation objects from ground-truth-like inputs.

    Args:
        specs: ``(object_id, label, points [N, 3])`` per object.
        observations: instance-labelled images (see :func:`select_best_views`); each object gets the
            one where it covers the largest area, or no view if it is never seen.
        boxes: optional ``{object_id -> AABB}`` (e.g. ground-truth boxes); others use the points' box.
        min_pixels: minimum visible area for a view.

    Returns:
        One :class:`RelationObject` per spec, in order.
    """
    specs = [(str(o), str(lab), np.asarray(p, dtype=np.float64)) for o, lab, p in specs]
    ids = [s[0] for s in specs]
    dup = sorted({o for o in ids if ids.count(o) > 1})
    if dup:
        raise ValueError(f"duplicate object ids: {dup}")
    labels = {o: lab for o, lab, _ in specs}
    views = select_best_views(observations, labels, ids, min_pixels) if observations else {}
    boxes = dict(boxes or {})
    out = []
    for oid, lab, pts in specs:
        if oid in boxes:
            out.append(RelationObject(oid, lab, pts, boxes[oid], views.get(oid)))
        else:
            if pts.ndim != 2 or pts.shape[-1] != 3 or len(pts) == 0:
                raise ValueError(f"object {oid}: points must be a non-empty [N, 3] array, got {pts.shape}")
            out.append(RelationObject.from_points(oid, lab, pts, views.get(oid)))
    return out


def objects_from_simulator(
    sim: Any,
    frames: Sequence[Any] = (),
    spacing: float = 0.02,
    min_points: int = 300,
    max_points: int = 20000,
    include_structural: bool = False,
    seed: int = 0,
) -> list[RelationObject]:
    """Ground-truth relation objects from a simulator (``dsg_env.sim`` API, duck-typed).

    Each object gets surface points from ``sim.object_points`` at about one point per ``spacing^2``
    of its box surface (clipped to ``[min_points, max_points]``; the relation stage's overlap
    distance assumes surfaces sampled every 1-2 cm, like the paper's 1 cm voxel maps), its
    ground-truth box, and its best view among ``frames`` (``geometry.Frame`` s with instance images).

    Args:
        sim: a simulator with ``objects()`` (``SimObject`` s) and ``object_points(id, n, seed)``.
        frames: observations to pick the views from.
        spacing: target point spacing (m).
        min_points, max_points: bounds of the point count per object.
        include_structural: also take floors, walls and ceilings.
        seed: base seed of the point sampling (object k uses ``seed + k``).
    """
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    specs, boxes = [], {}
    for k, o in enumerate(sim.objects()):
        if getattr(o, "structural", False) and not include_structural:
            continue
        sz = o.aabb.size
        area = 2.0 * (sz[0] * sz[1] + sz[1] * sz[2] + sz[0] * sz[2])
        n = int(np.clip(area / spacing**2, min_points, max_points))
        specs.append((o.object_id, o.object_type, sim.object_points(o.object_id, n, seed + k)))
        boxes[o.object_id] = o.aabb
    return build_relation_objects(specs, frames, boxes)
