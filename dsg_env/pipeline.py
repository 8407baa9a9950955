"""DSG: frames -> semantic Gaussian map -> change detection -> relations -> SceneGraph.

``DSG(config)`` is the one object users drive::

    dsg = DSG(DSGConfig(method="dsg"))
    dsg.run_stage(stage1, graph=False)     # update on each frame
    graph = dsg.run_stage(stage2).graph    # a revisit (begin_stage: the historical map is the map as it
                                           # stood), update on each frame, then the scene graph

Every method runs on the same perception and map code and differs only in its update rule
(:data:`METHODS`):

- ``dsg``: optimise, then current-view SSIM (Eqs. 5-6), then the optimal viewpoint for the
  uncertain objects (Eqs. 7-14); Missing objects are removed.
- ``dsg-single``: current view only (Uncertain counts as Stable).
- ``dsg-noremove``: states are computed but no object is culled (Gaussian pruning only).
- ``dynamicgsg``: render *before* optimising, SSIM < 0.15 removes (its public code's guards).
- ``conceptgraphs``: a static map; association by 3D point overlap (2.5 cm, FAISS) + semantics.

Change detection runs on revisits (stage >= 1), where a historical map exists.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable
from copy import deepcopy
from dataclasses import dataclass, field, replace

import numpy as np

from dsg_env import __version__
from dsg_env import config as _config
from dsg_env.change.config import ChangeConfig
from dsg_env.change.dual_view import ChangeReport, dual_view_update
from dsg_env.change.dynamicgsg import DynamicGSGConfig, dynamicgsg_update
from dsg_env.geometry import Frame
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState
from dsg_env.mapping import MapConfig, SemanticGaussianMap
from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.perception import make_detector
from dsg_env.perception.config import PerceptionConfig, with_noise_seed
from dsg_env.relations.config import DescriberConfig, ReasonerConfig, make_describer, make_reasoner
from dsg_env.relations.memo import RelationMemo
from dsg_env.relations.objects import RelationObject, View
from dsg_env.relations.reason import RelationConfig, reason_relations

__all__ = ["config_detector", "DSG", "DSGConfig", "METHODS", "MethodSpec", "SEED_CONSUMERS", "StageRun",
           "UpdateReport"]


@dataclass(frozen=True)
class MethodSpec:
    """How a method updates the map; everything else is shared."""

    name: str
    change: str  # "dual" | "dynamicgsg" | "none"
    optimal_view: bool = True
    remove: bool = True
    association: str = "mask"
    description: str = ""


METHODS: dict[str, MethodSpec] = {
    "dsg": MethodSpec("dsg", "dual", True, True, "mask", "DSG, dual-view remove (full)"),
    "dsg-single": MethodSpec("dsg-single", "dual", False, True, "mask", "DSG w/ single-view remove"),
    "dsg-noremove": MethodSpec("dsg-noremove", "dual", True, False, "mask", "DSG w/o remove object"),
    "dynamicgsg": MethodSpec("dynamicgsg", "dynamicgsg", False, True, "mask", "DynamicGSG-like baseline"),
    "conceptgraphs": MethodSpec("conceptgraphs", "none", False, False, "points", "ConceptGraphs-like baseline"),
}


#: The random consumers of a run, each with its own seed split from ``DSGConfig.seed`` (in this order;
#: a new consumer goes at the end, so the others keep their streams).
SEED_CONSUMERS: tuple[str, ...] = ("perception", "map", "relations")


@dataclass
class DSGConfig:
    """Full configuration of a run, one tree: recorded next to every result (:meth:`record`).

    Attributes:
        method: a key of :data:`METHODS` (its association mode is applied to the map's copy).
        perception: the detector and its settings (``DSGConfig(perception="oracle-noisy")`` is
            ``PerceptionConfig(kind="oracle-noisy")``).
        map, change, dynamicgsg, relations: the stages' settings.
        reasoner, describer: the relation reasoner and the visual describer (offline defaults:
            geometric, rule-based).
        visual_context: the paper's "w/ visual context" (descriptions given to the reasoner).
        floor_z: the floor height of the optimal-viewpoint search.
        seed: the root seed of every random consumer (:data:`SEED_CONSUMERS`: the perception noise,
            the map's keyframe window draws, the candidate-pair subsets); a consumer's own seed field
            left None is filled by :meth:`resolved` from it, an explicit one is kept.
    """

    method: str = "dsg"
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    map: MapConfig = field(default_factory=MapConfig)
    change: ChangeConfig = field(default_factory=ChangeConfig)
    dynamicgsg: DynamicGSGConfig = field(default_factory=DynamicGSGConfig)
    relations: RelationConfig = field(default_factory=RelationConfig)
    reasoner: ReasonerConfig = field(default_factory=ReasonerConfig)
    describer: DescriberConfig = field(default_factory=DescriberConfig)
    visual_context: bool = True
    floor_z: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.perception, str):  # DSGConfig(perception="oracle-noisy"): that detector's defaults
            self.perception = PerceptionConfig(kind=self.perception)

    def to_dict(self) -> dict:
        return _config.to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> DSGConfig:
        return _config.from_dict(cls, d)

    def validate(self) -> DSGConfig:
        """This level's rules; :func:`dsg_env.config.validate` checks the whole tree (``DSG`` does)."""
        if self.method not in METHODS:
            raise ValueError(f"method: unknown method {self.method!r}; choose one of {sorted(METHODS)}")
        if not isinstance(self.perception, PerceptionConfig):
            raise ValueError(f"perception: expected a PerceptionConfig, got {type(self.perception).__name__}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        return self

    def seeds(self) -> dict[str, int]:
        """The seed of each of :data:`SEED_CONSUMERS`: consumer ``i`` gets the 32-bit state of child ``i``
        of ``numpy.random.SeedSequence(seed).spawn(len(SEED_CONSUMERS))``, so the consumers draw
        independent streams and equal root seeds give equal runs."""
        children = np.random.SeedSequence(int(self.seed)).spawn(len(SEED_CONSUMERS))
        return {name: int(c.generate_state(1)[0]) for name, c in zip(SEED_CONSUMERS, children)}

    def resolved(self) -> DSGConfig:
        """What a ``DSG`` runs: a copy (never sharing a part with this one) with the method's map
        association mode and every unset (None) consumer seed filled from :meth:`seeds`; validated."""
        c = deepcopy(self)
        if c.method in METHODS:
            c.map.association.mode = METHODS[c.method].association
        s = c.seeds()
        c.perception = with_noise_seed(c.perception, s["perception"])
        if c.map.seed is None:
            c.map.seed = s["map"]
        if c.relations.candidates.seed is None:
            c.relations.candidates = replace(c.relations.candidates, seed=s["relations"])
        return _config.validate(c)

    def record(self) -> dict:
        """:meth:`to_dict` for a run's record: the same tree with every API key replaced by ``"<set>"``."""
        return _redacted(self.to_dict())


def _redacted(d):
    if isinstance(d, dict):
        return {k: ("<set>" if k == "api_key" and v is not None else _redacted(v)) for k, v in d.items()}
    if isinstance(d, list):
        return [_redacted(x) for x in d]
    return d


def config_detector(config: DSGConfig):
    """The detector ``config.perception`` names, its noise seeded from ``config.seed`` (unless set)."""
    return make_detector(with_noise_seed(config.perception, config.seeds()["perception"]))


@dataclass
class StageRun:
    """What :meth:`DSG.run_stage` did: the stage index, frames run and skipped, mapping seconds (without
    the graph), and the stage's scene graph (None with ``graph=False``)."""

    stage: int
    keyframes: int = 0
    skipped: int = 0
    seconds: float = 0.0
    graph: SceneGraph | None = None


@dataclass
class UpdateReport:
    keyframe: int
    stage: int
    n_detections: int = 0
    matched: int = 0
    created: int = 0
    skipped: str | None = None
    removed: list[int] = field(default_factory=list)
    change: ChangeReport | None = None
    seconds: dict[str, float] = field(default_factory=dict)


class DSG:
    """The dynamic scene graph builder (see the module docstring)."""

    def __init__(self, config: DSGConfig | None = None, detector=None, reasoner=None, describer=None):
        config = config if config is not None else DSGConfig()
        if config.method not in METHODS:
            raise ValueError(f"unknown method {config.method!r}; choose one of {sorted(METHODS)}")
        # a copy: the method's overrides and the seeds never reach the caller's config (or another DSG built from it)
        self.config = config.resolved()
        self.spec = METHODS[self.config.method]
        self.map = SemanticGaussianMap(self.config.map)
        self.detector = detector if detector is not None else make_detector(self.config.perception)
        self.reasoner = reasoner if reasoner is not None else make_reasoner(self.config.reasoner)
        self.describer = describer if describer is not None else make_describer(self.config.describer)
        self.historical: GaussianStore | None = None
        self.reports: list[UpdateReport] = []
        self.timings: Counter = Counter()
        self.n_frames: Counter = Counter()
        self.last_relation_report = None
        self.relation_memo = RelationMemo()  # relations of unchanged objects are not reasoned again
        self._stages_run = 0

    @property
    def stage(self) -> int:
        return self.map.stage

    def begin_stage(self) -> None:
        """Mark a revisit: snapshot the map as the historical map of the optimal-view comparison."""
        self.map.begin_stage()
        self.historical = self.map.store.clone()

    def update(self, frame: Frame, detections=None) -> UpdateReport:
        """Association, optimisation and change detection for one keyframe."""
        t0 = time.perf_counter()
        dets = self.detector.detect(frame) if detections is None else detections
        t1 = time.perf_counter()
        rep = UpdateReport(keyframe=frame.index, stage=self.stage, n_detections=len(dets))
        rep.seconds["perception"] = t1 - t0
        revisit = self.stage >= 1
        before = set(self.map.objects_by_id)
        if self.spec.change == "dynamicgsg" and revisit and self.map.check_frame(frame) is None:
            t = time.perf_counter()  # DynamicGSG judges the incoming frame on the map before integrating it
            checks = dynamicgsg_update(self.map, frame, self.config.dynamicgsg, remove=self.spec.remove)
            rep.change = ChangeReport(keyframe=frame.index, checks=checks,
                                      missing=[o for o, c in checks.items() if c.state == NodeState.MISSING])
            rep.seconds["change"] = time.perf_counter() - t
        ir = self.map.integrate(frame, dets)
        rep.seconds["integrate"] = ir.seconds
        if ir.skipped:
            rep.skipped = ir.skipped
            self.reports.append(rep)
            return rep
        rep.matched, rep.created = len(ir.matched), len(ir.created)
        created = set(ir.created.values())
        matched = set(ir.matched.values())
        t = time.perf_counter()
        self.map.optimize()
        self.map.prune()
        rep.seconds["optimize"] = time.perf_counter() - t
        if self.spec.change == "dual" and revisit:
            t = time.perf_counter()
            rep.change = dual_view_update(self.map, self.historical, matched, self.config.change,
                                          use_optimal_view=self.spec.optimal_view, remove=self.spec.remove,
                                          skip=created | self._this_stage(), floor_z=self.config.floor_z)
            rep.seconds["change"] = time.perf_counter() - t
            rep.seconds.update({f"change.{k}": v for k, v in rep.change.seconds.items()})
        rep.removed = sorted(before - set(self.map.objects_by_id))
        rep.seconds["total"] = time.perf_counter() - t0
        for k, v in rep.seconds.items():
            self.timings[k] += v
        self.n_frames[self.stage] += 1
        self.reports.append(rep)
        return rep

    def run_stage(self, frames: Iterable[Frame], graph: bool = True, relations: bool = True,
                  on_update: Callable[[Frame, UpdateReport], None] | None = None) -> StageRun:
        """One pass over a stage: a revisit (:meth:`begin_stage`) when the map already holds keyframes
        or an earlier stage ran, :meth:`update` on each frame (``on_update(frame, report)`` after each),
        then the scene graph (``graph=False``: none; ``relations=False``: nodes only)."""
        if self._stages_run or self.map.keyframes:
            self.begin_stage()
        self._stages_run += 1
        t0 = time.perf_counter()
        run = StageRun(stage=self.stage)
        for f in frames:
            rep = self.update(f)
            run.keyframes += 1
            run.skipped += rep.skipped is not None
            if on_update is not None:
                on_update(f, rep)
        run.seconds = time.perf_counter() - t0
        if graph:
            run.graph = self.scene_graph(relations=relations)
        return run

    def _this_stage(self) -> set[int]:
        """Objects created during the current stage: they are not in the historical map, so they are
        Appeared and not judged against it (a one-frame-old reconstruction would fail any SSIM test)."""
        return {o for o, ob in self.map.objects_by_id.items() if ob.stage_created >= self.stage}

    # ------------------------------------------------------------------------------------------
    def node_id(self, obj_id: int) -> str:
        return f"{self.map.objects_by_id[obj_id].label}_{obj_id}"

    def relation_objects(self, min_points: int = 5) -> list[RelationObject]:
        """The map's objects as the relation stage sees them (points, box, best view)."""
        out = []
        names = {oid: (self.node_id(oid), o.label) for oid, o in self.map.objects_by_id.items()}
        for info in self.map.objects():
            if len(info.points) < min_points:
                continue
            o = self.map.objects_by_id[info.obj_id]
            view = None
            bv = o.best_view
            if bv is not None and bv.mask.any():
                shown = set(np.unique(bv.labels_image).tolist())  # once per view, not once per map object
                view = View(bv.rgb, bv.mask, bv.labels_image.astype(np.int32),
                            {k: v for k, v in names.items() if k in shown},
                            instance_id=info.obj_id, frame_index=bv.keyframe)
            out.append(RelationObject(names[info.obj_id][0], info.label, info.points, info.box, view))
        return out

    def scene_graph(self, relations: bool = True) -> SceneGraph:
        """The current scene graph G = (V, E): map objects with states, edges from the reasoner."""
        g = SceneGraph(name=f"dsg:{self.config.method}", meta={"method": self.config.method,
                                                              "stage": self.stage,
                                                              "perception": getattr(self.detector, "name", "?")})
        for info in self.map.objects():
            if info.box is None:
                continue
            g.add_node(self.node_id(info.obj_id), info.label, state=info.state, box=info.box,
                       n_obs=info.n_obs, first_seen=info.first_seen, last_seen=info.last_seen,
                       feature=info.feature, attrs={"n_gaussians": info.n_gaussians, "map_id": info.obj_id})
        if relations:
            objs = [o for o in self.relation_objects() if o.object_id in g]
            describer = self.describer if self.config.visual_context else None
            rels, report = reason_relations(objs, self.reasoner, describer, self.config.relations, self.relation_memo)
            self.last_relation_report = report
            g.meta["relations"] = report.graph_meta()
            for r in rels:
                g.add_edge(r.subject, r.predicate, r.object, confidence=r.confidence, source=r.source)
        return g

    def points_by_node(self) -> dict[str, np.ndarray]:
        return {self.node_id(i.obj_id): i.points for i in self.map.objects()}

    def run_info(self) -> dict:
        """Configuration and backends, recorded next to results."""
        return {
            "package_version": __version__,
            "method": self.config.method,
            "config": self.config.record(),
            "perception": getattr(self.detector, "name", type(self.detector).__name__),
            "rasterizer_backend": self.map.backend_used,
            "reasoner": getattr(self.reasoner, "name", type(self.reasoner).__name__),
            "describer": getattr(self.describer, "name", None) if self.config.visual_context else None,
        }
