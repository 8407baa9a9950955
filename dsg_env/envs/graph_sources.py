"""Where the agent's scene graph comes from (``graph_source``).

- ``oracle``: the ground truth of the current scene, rebuilt from ``sim.objects()`` (see
  :func:`ground_truth_graph`); relocated objects carry state ``appeared``.
- ``dsg``, ``dsg-single``, ``dsg-noremove``, ``dynamicgsg``, ``conceptgraphs``: the live builder
  :class:`dsg_env.pipeline.DSG` with that method, fed the walkthrough frames, then
  ``begin_stage()``, then the agent's own frames (every ``graph_every``-th step).
- ``noisy-oracle``: the ground truth corrupted at the rates of a noise model
  (:mod:`dsg_env.envs.noisy_graph`).
- ``stale``: the graph of the walkthrough (the ground truth before the relocation), never updated.
- ``none``: an empty graph.

Every source has the same three calls: ``start(sim, walkthrough_frames)`` (walkthrough, before the
relocation), ``begin_episode(sim)`` (after the relocation), ``observe(sim, frame)`` (an agent frame),
and ``graph()`` (the graph as it stands).
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, fields, replace
from typing import TYPE_CHECKING

from dsg_env.geometry import Frame
from dsg_env.graph.relation_rules import support_predicate
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState

if TYPE_CHECKING:
    from dsg_env.pipeline import DSGConfig

__all__ = ["DSG_SOURCES", "GRAPH_SOURCES", "GraphSource", "ground_truth_graph", "make_graph_source"]

DSG_SOURCES = ("dsg", "dsg-single", "dsg-noremove", "dynamicgsg", "conceptgraphs")
GRAPH_SOURCES = ("oracle", "noisy-oracle", *DSG_SOURCES, "stale", "none")


def ground_truth_graph(sim, moved_ids=(), name: str = "oracle") -> SceneGraph:
    """The ground-truth graph of the simulator's current scene.

    Nodes: every non-structural object (label = AI2-THOR type, box = its world AABB), state
    ``appeared`` for ids in ``moved_ids`` and ``stable`` otherwise. Edges: ``in`` / ``on`` from each
    object to its parent receptacle (when the parent is itself a node; the floor is not), the
    support edges of :func:`dsg_env.data.gt_relations.gt_relations` without its box relations.
    """
    moved = set(moved_ids)
    g = SceneGraph(name=name, meta={"source": name})
    objs = [o for o in sim.objects() if not o.structural]
    for o in objs:
        g.add_node(o.object_id, o.object_type, state=NodeState.APPEARED if o.object_id in moved else NodeState.STABLE,
                   box=o.aabb, n_obs=1)
    for o in objs:
        for p in o.parent_receptacles:
            if p in g and p != o.object_id:
                g.add_edge(o.object_id, support_predicate(o.inside), p, source="gt")
    return g


class GraphSource:
    """Base: an empty graph that never changes (the ``none`` source)."""

    name = "none"
    renders_walkthrough = False  # whether start() needs the rendered walkthrough frames
    # graph() returns a new SceneGraph whenever the graph changes and never edits one it returned, so
    # the env keeps its encoder table while graph() returns the same object (a source that edits its
    # graph in place sets this False)
    fresh_graphs = True

    def __init__(self):
        self._graph = SceneGraph(name=self.name, meta={"source": self.name})

    def start(self, sim, walkthrough_frames: list[Frame]) -> None:
        self._graph = SceneGraph(name=self.name, meta={"source": self.name})

    def begin_episode(self, sim, moved_ids=()) -> None:
        pass

    def set_moved(self, sim, moved_ids) -> None:
        pass

    def observe(self, sim, frame: Frame) -> None:
        pass

    def graph(self) -> SceneGraph:
        return self._graph


class OracleSource(GraphSource):
    name = "oracle"

    def begin_episode(self, sim, moved_ids=()) -> None:
        self._moved = tuple(moved_ids)
        self._version = sim.scene_version
        self._graph = ground_truth_graph(sim, self._moved, self.name)

    def set_moved(self, sim, moved_ids) -> None:
        """A relocation event happened during the episode: the ground truth changes."""
        self._moved = tuple(moved_ids)
        self._version = None

    def observe(self, sim, frame: Frame) -> None:
        v = sim.scene_version
        if v is None or v != self._version:  # objects only change with relocation events
            self._version = v
            self._graph = ground_truth_graph(sim, self._moved, self.name)


class StaleSource(GraphSource):
    """The walkthrough's ground truth (before the relocation), frozen."""

    name = "stale"

    def start(self, sim, walkthrough_frames: list[Frame]) -> None:
        self._graph = ground_truth_graph(sim, (), self.name)


def _env_dsg_config():
    from dsg_env.pipeline import DSGConfig

    cfg = DSGConfig()
    cfg.map.width, cfg.map.height = 80, 60  # the env's small mapping resolution (a reset maps its walkthrough)
    # Half of the optimal-view stage's work (Eq. 7's viewpoint search 30 -> 15 steps, the refinement before Eq. 14
    # 20 -> 10): that stage was 40% of 300 random live-dsg steps (14 of 60 updates, ~0.6 s each). Measured
    # interleaved (2026-12-25, load ~4): 300 steps 22.6-24.0 steps/s against 15.2-21.2; the planner on
    # MovedObjectSearch-Kitchen, seeds 140-149 (tuning): the same 10 successes and episodes, node F1 0.703 vs
    # 0.705, 11.0 vs 13.7 s an episode; seeds 180-199 (report): success 0.90 either way, SPL 0.391 vs 0.387, F1
    # 0.759 vs 0.753, MRR 0.083 vs 0.067, 13.0 vs 16.4 s an episode (results/agents_learning/
    # planner_env_optimal_view_seeds{140,180}.jsonl). The Dyn-THOR benchmark keeps the full stage.
    cfg.change.optimal.iterations, cfg.change.optimal.refine_iterations = 15, 10
    # 6 map iterations per keyframe (the benchmark's 10 at 160x120): with the lighter optimal-view stage the map
    # optimisation was ~60% of 300 random steps. Measured against that tree, the planner as above: seeds 140-149
    # (tuning) the same 10 successes and episodes, F1 0.706 vs 0.703, 7.7 vs 10.1 s an episode; seeds 220-239
    # (report): success 0.80 either way, SPL 0.328 vs 0.339, F1 0.746 vs 0.749, MRR 0.083 vs 0.067 (one more
    # ghost of 60 moved objects), 59 vs 73 ms an episode step, resets included
    # (results/agents_learning/planner_env_map_iterations_seeds{140,220}.jsonl)
    cfg.map.optim.iterations = 6
    return cfg


#: Shorthands of ``EnvConfig(dsg={...})`` for fields of the DSG tree (the env's former own knobs).
DSG_SHORTHANDS: dict[str, str] = {"map_width": "map.width", "map_height": "map.height",
                                  "perception": "perception", "seed": "seed"}


@dataclass
class DSGSourceConfig:
    """Settings of a live DSG-family source.

    Attributes:
        dsg: the :class:`~dsg_env.pipeline.DSGConfig` the source builds its DSG from (its method is
            the source's name); None: ``DSGConfig()`` at an 80x60 mapping resolution, 6 map iterations
            per keyframe and a lighter optimal-view stage (15 viewpoint-search steps, 10 refinement steps).
        relations: run the relation reasoner when the graph is read (edges).
        threads: torch and numba threads of the source's map work (the walkthrough mapping and every
            update; :func:`~dsg_env.splat.threads.limited_threads`, the process's sizes restored after
            it); None: the process's own pools.
    """

    dsg: DSGConfig | None = None
    relations: bool = True
    # 1: with other processes on the cores (vector-env workers, a training run: load 5-6 on 2 cores) 300 live
    # dsg steps ran 2.4-2.7 steps/s on pools of 2 threads and 13.7 on 1 (dsg_env/splat/threads.py)
    threads: int | None = 1

    def __post_init__(self):
        if self.threads is not None and (not isinstance(self.threads, int) or isinstance(self.threads, bool)
                                         or self.threads < 1):
            raise ValueError(f"dsg: threads must be None or an int >= 1, got {self.threads!r}")

    @staticmethod
    def _config_types() -> dict:
        """Names of the annotations :mod:`dsg_env.config` resolves (the pipeline loads only when asked:
        an env with an oracle graph source never imports torch)."""
        from dsg_env.pipeline import DSGConfig

        return {"DSGConfig": DSGConfig}

    def dsg_config(self) -> DSGConfig:
        """The DSG tree this source builds from (``dsg``; None: the env's defaults, :func:`_env_dsg_config`)."""
        return _env_dsg_config() if self.dsg is None else self.dsg

    @classmethod
    def coerce(cls, value) -> DSGSourceConfig:
        """A ``DSGSourceConfig``, a ``DSGConfig`` (relations on), or a dict of this class's fields
        (``dsg`` as a ``DSGConfig`` or its ``to_dict`` data, partial allowed) and of
        :data:`DSG_SHORTHANDS` (``{"map_width": 64, "map_height": 48, "perception": "oracle-noisy",
        "seed": 3}``, applied to ``dsg``); ``ValueError`` naming an unknown key."""
        from dsg_env import config as _config
        from dsg_env.pipeline import DSGConfig

        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, DSGConfig):
            return cls(dsg=value)
        if not isinstance(value, dict):
            raise ValueError(f"dsg: expected a DSGSourceConfig, DSGConfig or dict, got {type(value).__name__}")
        d = dict(value)
        own = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(own) - set(DSG_SHORTHANDS))
        if unknown:
            raise ValueError(f"dsg: unknown key(s) {unknown}; known: {', '.join(own + list(DSG_SHORTHANDS))}")
        dsg = d.pop("dsg", None)
        if isinstance(dsg, dict):
            dsg = DSGConfig.from_dict(_merged(_config.to_dict(_env_dsg_config()), dsg))
        sets = [f"{DSG_SHORTHANDS[k]}={json.dumps(d.pop(k))}" for k in list(d) if k in DSG_SHORTHANDS]
        if sets:
            dsg = _config.override(_env_dsg_config() if dsg is None else dsg, sets)
        return cls(dsg=dsg, **d)


def _merged(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


class DSGSource(GraphSource):
    """A :class:`dsg_env.pipeline.DSG` builder of the given method.

    With a ``cache_dir`` (:mod:`dsg_env.envs.map_cache`) the stage-1 map of a walkthrough is built
    once and loaded on every later start with the same inputs; ``cache_status`` says which happened
    (``"hit"``, ``"miss"``: mapped and stored, ``"off"``: no cache or frames without known cameras).
    """

    renders_walkthrough = True

    def __init__(self, method: str, config: DSGSourceConfig | dict | None = None, cache_dir: str | None = None):
        from dsg_env.pipeline import METHODS

        if method not in METHODS:
            raise ValueError(f"unknown DSG method {method!r}; choose one of {sorted(METHODS)}")
        self.name = method
        self.config = DSGSourceConfig.coerce(config)
        super().__init__()
        self.dsg = None
        self._index = 0
        self.cache_dir = cache_dir or None
        self.cache_status = "off"

    def _new(self):
        from dsg_env.pipeline import DSG

        return DSG(replace(self.config.dsg_config(), method=self.name))

    def record(self) -> dict:
        """The full DSG tree this source runs (seeds and the method's overrides applied), for a record."""
        return replace(self.config.dsg_config(), method=self.name).resolved().record()

    def _numbered(self, frame: Frame) -> Frame:
        f = copy.copy(frame)
        f.index = self._index  # keyframe indices increase across walkthrough and episode
        self._index += 1
        return f

    def start(self, sim, walkthrough_frames: list[Frame]) -> None:
        from dsg_env.splat.threads import limited_threads

        with limited_threads(self.config.threads):
            self._start(sim, walkthrough_frames)

    def _start(self, sim, walkthrough_frames: list[Frame]) -> None:
        from dsg_env.envs.map_cache import MapCache, Walkthrough, cache_inputs, cache_key

        self.dsg = self._new()
        self._index = 0
        self.cache_status = "off"
        cache = key = inputs = None
        if self.cache_dir and isinstance(walkthrough_frames, Walkthrough):  # cameras known without rendering
            cache = MapCache(self.cache_dir)
            inputs = cache_inputs(sim, walkthrough_frames, self.dsg.config.record(), self.config.relations)
            key = cache_key(inputs)
            graph = cache.load(key, self.dsg)
            if graph is not None:
                self._index = len(walkthrough_frames)
                self._graph = graph
                self.cache_status = "hit"
                return
        run = self.dsg.run_stage((self._numbered(f) for f in walkthrough_frames), relations=self.config.relations)
        self._graph = run.graph
        if cache is not None:
            cache.store(key, self.dsg, self._graph, inputs)
            self.cache_status = "miss"

    def begin_episode(self, sim, moved_ids=()) -> None:
        self.dsg.begin_stage()

    def observe(self, sim, frame: Frame) -> None:
        from dsg_env.splat.threads import limited_threads

        with limited_threads(self.config.threads):
            self.dsg.update(self._numbered(frame))  # the episode's stage runs online, one agent frame at a time
            self._graph = self.dsg.scene_graph(relations=self.config.relations)


def make_graph_source(name: str, dsg_config: DSGSourceConfig | dict | None = None, cache_dir: str | None = None,
                      noise=None) -> GraphSource:
    """The source called ``name`` (one of :data:`GRAPH_SOURCES`); DSG-family sources cache their
    walkthrough maps in ``cache_dir`` (None: no cache); ``noise``: the ``noisy-oracle``'s
    :class:`~dsg_env.envs.noisy_graph.NoiseModel` (or what ``NoiseModel.coerce`` accepts)."""
    if name == "oracle":
        return OracleSource()
    if name == "noisy-oracle":
        from dsg_env.envs.noisy_graph import NoisyOracleSource

        return NoisyOracleSource(noise)
    if name == "stale":
        return StaleSource()
    if name == "none":
        return GraphSource()
    if name in DSG_SOURCES:
        return DSGSource(name, dsg_config, cache_dir)
    raise ValueError(f"unknown graph_source {name!r}; choose one of {list(GRAPH_SOURCES)}")
