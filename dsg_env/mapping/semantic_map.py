"""The semantic 3D Gaussian map: one Gaussian set per object plus a background set.

Per keyframe (paper Section "Object Representation and Association"):

1. render every map object in the frustum to a mask, associate detections by rendered-mask IoU
   plus semantic similarity (Eqs. 1-3, greedy), update matched features by Eq. 4;
2. seed Gaussians by back-projecting masked depth: unmatched detections become new objects,
   matched ones grow where their render does not cover the detection yet, the background grows
   where nothing is mapped;
3. optimise the Gaussians of the current window through the differentiable rasterizer (colour
   L1 + SSIM, depth L1, object channels against the keyframe's object masks), then prune.

Steps 1-2 (:meth:`SemanticGaussianMap.integrate`) and 3 (:meth:`SemanticGaussianMap.optimize`) are
separate so that change detection can render before (DynamicGSG) or after (DSG) optimising.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import torch

from dsg_env.geometry import AABB, TELEPORTED, Frame, aabb_from_points, backproject, project
from dsg_env.graph.state import NodeState
from dsg_env.mapping import optimization
from dsg_env.mapping.association import AssociationResult, associate, point_overlap_matrix
from dsg_env.mapping.config import MapConfig
from dsg_env.mapping.gaussians import BACKGROUND_ID, GaussianStore
from dsg_env.mapping.keyframes import Keyframe, resize_frame, resize_mask
from dsg_env.mapping.merge import merge_pairs
from dsg_env.mapping.objects import BestView, MapObject
from dsg_env.mapping.render import MapRender, render_gaussians
from dsg_env.mapping.support import Support, detection_points
from dsg_env.perception.detection import Detection, validate_detections

__all__ = ["IntegrateReport", "ObjectInfo", "SemanticGaussianMap"]

log = logging.getLogger(__name__)


@dataclass
class IntegrateReport:
    """What :meth:`SemanticGaussianMap.integrate` did with one frame."""

    keyframe: int
    skipped: str | None = None
    matched: dict[int, int] = field(default_factory=dict)  # detection index -> object id
    created: dict[int, int] = field(default_factory=dict)  # detection index -> new object id
    association: AssociationResult | None = None
    added_gaussians: int = 0
    seconds: float = 0.0


@dataclass
class ObjectInfo:
    """Query result for one map object."""

    obj_id: int
    label: str
    feature: np.ndarray
    n_obs: int
    n_gaussians: int
    points: np.ndarray  # [P, 3] Gaussian means (opacity above the point threshold)
    box: AABB | None
    first_seen: int
    last_seen: int
    state: str


class SemanticGaussianMap:
    """Objects as Gaussian sets, associated and optimised frame by frame.

    Example:
        >>> m = SemanticGaussianMap(MapConfig())               # doctest: +SKIP
        >>> for frame in frames:                                # doctest: +SKIP
        ...     m.update(frame, detector.detect(frame))
        >>> [o.label for o in m.objects()]                      # doctest: +SKIP
    """

    def __init__(self, config: MapConfig | None = None):
        self.config = config or MapConfig()
        self.store = GaussianStore.empty(self.config.device)
        self.objects_by_id: dict[int, MapObject] = {}
        self.keyframes: list[Keyframe] = []
        self._stage_start = 0  # first keyframe of the current stage
        self.removed: list[dict] = []  # history of removed objects (change detection records why)
        self.merged: list[dict] = []  # duplicate fragments folded into another object (mapping.merge)
        self.transitions: list[dict] = []  # every state change of an object and its reason (set_state)
        self.stage = 0
        self._next_id = 1
        self._rng = np.random.default_rng(0 if self.config.seed is None else self.config.seed)
        self.timings: Counter = Counter()
        self.backend_used: str | None = None

    # ------------------------------------------------------------------------------------------
    # queries
    # ------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.objects_by_id)

    def node_points(self, obj_id: int, min_opacity: float = 0.1) -> np.ndarray:
        """The points a node is evaluated and reasoned on (``MapConfig.node_points``)."""
        if self.config.node_points == "support":
            o = self.objects_by_id[obj_id]
            if o.support is None:
                return np.zeros((0, 3))
            return o.support.node_points(self.config.support_min_votes, self.config.support_vote_after, o.n_obs)
        if self.config.node_points != "gaussians":
            raise ValueError(f"unknown MapConfig.node_points {self.config.node_points!r} (support | gaussians)")
        return self.object_points(obj_id, min_opacity)

    def object_points(self, obj_id: int, min_opacity: float = 0.1) -> np.ndarray:
        sel = self.store.obj_ids == obj_id
        sel &= self.store.opacities.detach() >= min_opacity
        return self.store.means.detach()[sel].cpu().numpy().astype(np.float64)

    def objects(self, min_opacity: float = 0.1) -> list[ObjectInfo]:
        counts = self.store.object_counts()
        out = []
        for oid in sorted(self.objects_by_id):
            o = self.objects_by_id[oid]
            pts = self.node_points(oid, min_opacity)
            out.append(ObjectInfo(oid, o.label, o.feature, o.n_obs, counts.get(oid, 0), pts,
                                  aabb_from_points(pts) if len(pts) else None, o.first_seen, o.last_seen, o.state))
        return out

    def in_frustum_fraction(self, obj_id: int, K: np.ndarray, T_wc: np.ndarray, width: int, height: int,
                            store: GaussianStore | None = None) -> float:
        """Fraction of the object's Gaussian means that project inside the image, in front of the camera."""
        store = store or self.store
        pts = store.means.detach()[store.obj_ids == obj_id].cpu().numpy()
        if len(pts) == 0:
            return 0.0
        uv, z = project(pts, K, T_wc)
        inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        return float(inside.mean())

    def visible_objects(self, K: np.ndarray, T_wc: np.ndarray, width: int, height: int,
                        min_fraction: float = 0.0, store: GaussianStore | None = None) -> list[int]:
        """Ids of map objects with more than ``min_fraction`` of their Gaussians in the frustum."""
        store = store or self.store
        if len(store) == 0:
            return []
        means = store.means.detach().cpu().numpy()
        ids = store.obj_ids.cpu().numpy()
        uv, z = project(means, K, T_wc)
        inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        out = []
        for oid in np.unique(ids[ids != BACKGROUND_ID]):
            sel = ids == oid
            frac = inside[sel].mean()
            if frac > min_fraction and int(oid) in self.objects_by_id:
                out.append(int(oid))
        return out

    def render(self, K: np.ndarray, T_wc: np.ndarray, width: int | None = None, height: int | None = None,
               object_ids: list[int] | None = None, store: GaussianStore | None = None) -> MapRender:
        """Render the map (or another store such as the historical map) from any camera."""
        store = store or self.store
        with torch.no_grad():
            r = render_gaussians(store, K, width or self.config.width, height or self.config.height, T_wc=T_wc,
                                 object_ids=object_ids, backend=self.config.backend)
        self.backend_used = r.backend
        return r

    # ------------------------------------------------------------------------------------------
    # per-keyframe update
    # ------------------------------------------------------------------------------------------
    def begin_stage(self) -> None:
        """Mark a revisit: objects created from now on belong to the next stage."""
        self.stage += 1
        self._stage_start = len(self.keyframes)  # the pose-jump guard restarts: a revisit may begin anywhere

    def update(self, frame: Frame, detections: list[Detection]) -> IntegrateReport:
        """Associate + seed, then optimise the window and prune (the whole mapping step)."""
        rep = self.integrate(frame, detections)
        if rep.skipped is None:
            self.optimize()
            self.prune()
        return rep

    def check_frame(self, frame: Frame) -> str | None:
        """Why ``frame`` cannot be integrated (invalid, no depth, pose jump), or None.

        The pose-jump guard (``max_pose_jump``) catches a tracked pose gone wrong; a frame whose
        ``meta[TELEPORTED]`` is set was placed at a known pose, so it never trips it."""
        try:
            frame.validate()
        except ValueError as e:
            return str(e)
        valid = np.isfinite(frame.depth) & (frame.depth > 0)
        if not valid.any():
            return f"frame {frame.index}: no valid depth (zero or invalid everywhere)"
        if len(self.keyframes) > self._stage_start and not frame.meta.get(TELEPORTED):
            jump = float(np.linalg.norm(np.asarray(frame.T_wc)[:3, 3] - self.keyframes[-1].T_wc[:3, 3]))
            if jump > self.config.max_pose_jump:
                return (f"frame {frame.index}: camera moved {jump:.2f} m since the last keyframe "
                        f"(> max_pose_jump={self.config.max_pose_jump}); pose rejected")
        return None

    def integrate(self, frame: Frame, detections: list[Detection]) -> IntegrateReport:
        """Association (Eqs. 1-4) and Gaussian seeding for one frame; no optimisation."""
        t0 = time.perf_counter()
        cfg = self.config
        rep = IntegrateReport(keyframe=frame.index)
        reason = self.check_frame(frame)
        if reason is None:
            try:
                validate_detections(detections, frame)
            except ValueError as e:
                reason = str(e)
        if reason is not None:
            log.warning("skipping %s", reason)
            rep.skipped = reason
            return rep
        W, H = cfg.width, cfg.height
        f = resize_frame(frame, W, H)
        masks = np.stack([resize_mask(d.mask, W, H) for d in detections]) if detections else np.zeros((0, H, W), bool)
        feats = np.stack([d.feature for d in detections]) if detections else np.zeros((0, 1), np.float32)

        # 1. render the objects in the frustum and associate
        vis = self.visible_objects(f.K, f.T_wc, W, H)
        if len(self.store):
            r = self.render(f.K, f.T_wc, W, H, object_ids=vis)
            obj_masks = r.object_masks(cfg.association.rendered_mask_threshold)
            alpha = r.alpha.cpu().numpy()
        else:
            obj_masks, alpha = np.zeros((0, H, W), bool), np.zeros((H, W), np.float32)
        obj_feats = np.stack([self.objects_by_id[o].feature for o in vis]) if vis else np.zeros((0, feats.shape[1]))
        if len(vis) and obj_feats.shape[1] != feats.shape[1] and len(detections):
            raise ValueError(f"frame {frame.index}: detection features have {feats.shape[1]} dims, "
                             f"map features {obj_feats.shape[1]}; use one detector per map")
        s_geo, det_pts = None, None
        if cfg.association.mode == "points":
            det_pts = [backproject(f.depth, f.K, f.T_wc, mask=mk) for mk in masks]
            clouds = [self.objects_by_id[o].cloud for o in vis]
            s_geo = point_overlap_matrix(det_pts, [c if c is not None else np.zeros((0, 3)) for c in clouds],
                                         cfg.association.point_radius)
        elif cfg.association.mode != "mask":
            raise ValueError(f"unknown association mode {cfg.association.mode!r} (mask | points)")
        res = associate(masks, feats, obj_masks, obj_feats, vis, cfg.association, s_geometry=s_geo)
        rep.association = res

        # 2. bookkeeping and seeding
        labels = np.zeros((H, W), np.int32)
        unmapped = alpha < cfg.seeding.unmapped_alpha
        before = len(self.store)
        order = np.argsort([d.area for d in detections])[::-1]  # small objects paint over large ones
        for i in order:
            d, m = detections[i], masks[i]
            oid = res.matches[i]
            if oid is None:
                oid = self._new_object(d, f.index)
                rep.created[int(i)] = oid
                seed = m
            else:
                self.objects_by_id[oid].observe(d.feature, d.label, d.score, f.index)
                rep.matched[int(i)] = oid
                seed = m & unmapped
            self.objects_by_id[oid].seen_in.add((self.stage, int(f.index)))
            if d.source_id:
                self.objects_by_id[oid].source_ids[d.source_id] += 1
            if det_pts is not None:
                self._grow_cloud(self.objects_by_id[oid], det_pts[i])
            if cfg.node_points == "support":
                self._grow_support(self.objects_by_id[oid], f, m)
            labels[m] = oid
            small = int(m.sum()) < cfg.seeding.small_object_fraction * W * H  # small objects: every pixel seeds
            self._seed(f, seed, oid, 1 if small else cfg.seeding.object_stride, footprint=cfg.seeding.object_stride)
        for i in order:  # best views once every detection of the frame is labelled
            oid = res.matches[i] if res.matches[i] is not None else rep.created[int(i)]
            self._update_best_view(oid, f, masks[i], labels)
        background = unmapped & ~masks.any(axis=0)
        self._seed(f, background, BACKGROUND_ID, cfg.seeding.background_stride)
        rep.added_gaussians = len(self.store) - before
        self.keyframes.append(Keyframe(f.index, f.rgb, f.depth.astype(np.float32), f.K, np.asarray(f.T_wc),
                                       labels, self.stage))
        if cfg.merge.enabled and len(self.keyframes) % max(1, cfg.merge.every) == 0:
            for keep, drop in merge_pairs(self.objects_by_id, cfg.merge):
                self.merge_objects(keep, drop)
                for d in (rep.matched, rep.created):
                    for k, v in d.items():
                        if v == drop:
                            d[k] = keep
        rep.seconds = time.perf_counter() - t0
        self.timings["integrate"] += rep.seconds
        return rep

    def _new_object(self, d: Detection, keyframe: int) -> int:
        oid = self._next_id
        self._next_id += 1
        o = MapObject(oid, d.feature.astype(np.float32), n_obs=1, first_seen=keyframe, last_seen=keyframe,
                      stage_created=self.stage, state=NodeState.STABLE if self.stage == 0 else NodeState.APPEARED)
        o.label_votes[d.label] += d.score
        self.objects_by_id[oid] = o
        return oid

    def _grow_cloud(self, o: MapObject, pts: np.ndarray) -> None:
        """Accumulate detection points, voxel-downsampled at the overlap radius (open3d)."""
        import open3d as o3d

        allp = pts if o.cloud is None else np.concatenate([o.cloud, pts])
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(allp))
        o.cloud = np.asarray(pc.voxel_down_sample(self.config.association.point_radius).points)

    def _grow_support(self, o: MapObject, f: Frame, mask: np.ndarray) -> None:
        """Add a detection's back-projected depth to the object's support."""
        pts = detection_points(f, mask, self.config)
        if len(pts) == 0:
            return
        if o.support is None:
            o.support = Support.for_map(self.config)
        o.support.add(pts)

    def _update_best_view(self, oid: int, f: Frame, mask: np.ndarray, labels: np.ndarray) -> None:
        o = self.objects_by_id[oid]
        area = int(mask.sum())
        if o.best_view is None or area > o.best_view.area:
            o.best_view = BestView(f.index, area, f.rgb, mask.copy(), labels.copy())

    def _seed(self, f: Frame, mask: np.ndarray, oid: int, stride: int, footprint: int | None = None) -> None:
        """Back-project every ``stride``-th masked pixel; Gaussians sized for a ``footprint``-pixel spacing."""
        s = self.config.seeding
        depth = np.where((f.depth >= s.min_depth) & (f.depth <= s.max_depth), f.depth, 0.0)
        pts, pix = backproject(depth, f.K, f.T_wc, mask=mask, stride=stride, return_pixels=True)
        if len(pts) == 0:
            return
        z = depth[pix[:, 0], pix[:, 1]]
        scales = s.scale_factor * max(stride, footprint or stride) * z / f.K[0, 0]
        colors = f.rgb[pix[:, 0], pix[:, 1]].astype(np.float32) / 255.0
        quats = None
        if s.thickness < 1.0:
            # a disc facing the camera: local z along the viewing ray, thin along it (q turns e_z onto the ray)
            ray = pts - np.asarray(f.T_wc)[:3, 3]
            ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-9)
            ray[ray[:, 2] < 0] *= -1.0  # a disc is symmetric: keep 1 + d_z >= 1
            quats = np.stack([1.0 + ray[:, 2], -ray[:, 1], ray[:, 0], np.zeros(len(ray))], 1)
            quats /= np.linalg.norm(quats, axis=1, keepdims=True)
            scales = scales[:, None] * np.array([1.0, 1.0, s.thickness])
        self.store.append(pts, scales, colors, oid, opacity=s.init_opacity, quats=quats)

    # ------------------------------------------------------------------------------------------
    # optimisation and pruning
    # ------------------------------------------------------------------------------------------
    def optimize(self, iterations: int | None = None, keyframes: list[Keyframe] | None = None,
                 only: list[int] | None = None, lr_scale: dict[str, float] | None = None) -> list[float]:
        """Optimise the Gaussians on the current window; returns the loss per iteration
        (:func:`dsg_env.mapping.optimization.optimize`, which documents the arguments)."""
        return optimization.optimize(self, iterations, keyframes, only, lr_scale)

    def prune(self) -> int:
        """Remove transparent or huge Gaussians; objects left without Gaussians are dropped."""
        p = self.config.prune
        with torch.no_grad():
            keep = (self.store.opacities >= p.min_opacity) & (self.store.scales.max(dim=1).values <= p.max_scale)
        n = self.store.keep(keep)
        counts = self.store.object_counts()
        for oid in [o for o in self.objects_by_id if counts.get(o, 0) == 0]:
            self.remove_object(oid, reason="pruned: no Gaussians left")
        return n

    def merge_objects(self, keep: int, drop: int) -> None:
        """Fold object ``drop`` into ``keep``: Gaussians, support, votes, features (Eq. 4 weights), views."""
        a, b = self.objects_by_id[keep], self.objects_by_id.pop(drop)
        self.store.relabel(drop, keep)
        for kf in self.keyframes:
            kf.labels[kf.labels == drop] = keep
        for o in (*self.objects_by_id.values(), b):
            if o.best_view is not None:
                o.best_view.labels_image[o.best_view.labels_image == drop] = keep
        f = a.n_obs * a.feature + b.n_obs * b.feature  # Eq. 4 over both objects' observations
        n = float(np.linalg.norm(f))
        a.feature = (f / n if n > 0 else a.feature).astype(np.float32)
        a.n_obs += b.n_obs
        a.label_votes.update(b.label_votes)
        a.source_ids.update(b.source_ids)
        a.seen_in |= b.seen_in
        a.vanished_in |= b.vanished_in
        a.first_seen, a.last_seen = min(a.first_seen, b.first_seen), max(a.last_seen, b.last_seen)
        if b.support is not None:
            if a.support is None:
                a.support = b.support
            else:
                a.support.absorb(b.support)
        if b.cloud is not None:
            a.cloud = b.cloud if a.cloud is None else np.concatenate([a.cloud, b.cloud])
        if b.best_view is not None and (a.best_view is None or b.best_view.area > a.best_view.area):
            a.best_view = b.best_view
            a.best_view.mask = a.best_view.mask | (a.best_view.labels_image == keep)
        self.merged.append({"kept": keep, "dropped": drop, "stage": self.stage, "label": b.label})

    def set_state(self, obj_id: int, state: NodeState | str, reason: str) -> bool:
        """The one way an object's change state changes after its creation; the change is recorded in
        ``transitions`` with ``reason``. Returns whether the state changed (setting the current state is
        a no-op, not recorded).

        Raises:
            KeyError: no object ``obj_id`` in the map.
            ValueError: an unknown state, an empty reason, or ``appeared`` (an object is Appeared only
                from its creation in a revisit stage, never by a transition).
        """
        new = NodeState.parse(state)
        if obj_id not in self.objects_by_id:
            raise KeyError(f"set_state: no object {obj_id} in the map")
        if not str(reason).strip():
            raise ValueError("set_state needs a reason")
        o = self.objects_by_id[obj_id]
        if new == o.state:
            return False
        if new == NodeState.APPEARED:
            raise ValueError(f"set_state: object {obj_id} ({o.state}) cannot become appeared: an object is "
                             "Appeared only from its creation in a revisit stage")
        self.transitions.append({"obj_id": obj_id, "label": o.label, "from": str(o.state), "to": str(new),
                                 "reason": str(reason), "stage": self.stage,
                                 "keyframe": self.keyframes[-1].index if self.keyframes else None})
        o.state = new
        return True

    def remove_object(self, obj_id: int, reason: str, extra_gaussians: torch.Tensor | None = None) -> int:
        """Delete an object and its Gaussians (plus ``extra_gaussians`` [N] bool); record it in ``removed``."""
        o = self.objects_by_id.pop(obj_id, None)
        sel = self.store.obj_ids == obj_id
        if extra_gaussians is not None:
            sel |= extra_gaussians
        pts = self.object_points(obj_id)
        n = self.store.keep(~sel)
        if o is not None:
            self.removed.append({"obj_id": obj_id, "label": o.label, "reason": reason, "stage": self.stage,
                                 "last_seen": o.last_seen, "n_gaussians": n, "stage_created": o.stage_created,
                                 "source_ids": dict(o.source_ids),
                                 "box": aabb_from_points(pts).to_dict() if len(pts) else None})
        return n
