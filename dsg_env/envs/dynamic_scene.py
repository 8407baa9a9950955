"""``DynamicSceneEnv``: a room whose objects move, seen through RGB-D, a pose and a scene graph.

## Description

Each episode: (1) a room is loaded (a FloorPlan name, or one drawn from a room kind) in the
``simulator`` backend (any :class:`~dsg_env.sim.base.EmbodiedSimulator`: built-in or AI2-THOR); (2) a
*walkthrough*: a fixed coverage tour teleports a camera through viewpoints spread over the
reachable grid (four headings each, looking ``walkthrough_horizon`` degrees down) and the graph
source builds its prior scene graph from it (DSG-family sources map the rendered frames, then
``begin_stage()``; ``stale`` keeps the ground truth of this moment). The tour depends on the layout
alone (not on the agent's random start), so DSG-family sources map it once per layout and load the
map from ``cache_dir`` on later resets (:mod:`dsg_env.envs.map_cache`); (3) a *relocation event*
moves up to ``num_moved`` movable objects (``sim.relocate``), optionally again at the steps in
``events``; (4) the agent acts from a random reachable start, and the graph is kept up to date
from the agent's own frames every ``graph_every`` steps. The task hooks (:meth:`_task_reset`,
:meth:`_task_step`) set the goal, reward and success; this base class alone has none (reward 0,
``Stop`` terminates).

## Action Space

``Discrete(6)``: 0 MoveAhead (0.25 m), 1 RotateLeft (30 deg), 2 RotateRight (30 deg), 3 LookUp
(30 deg), 4 LookDown (30 deg), 5 Stop.

## Observation Space

``Dict``: ``rgb`` uint8 ``[H, W, 3]``; ``depth`` float32 ``[H, W, 1]`` metres (0 invalid, clipped at
``max_depth``); ``pose`` float32 ``[6]`` = (x, y, z of the camera, cos yaw, sin yaw, horizon in
radians, positive looking down); ``goal`` ``Discrete(len(categories))`` (the target category
index; 0 for tasks without one); and the :class:`~dsg_env.graph.encode.GraphEncoder` arrays
``node_feats [MAX_N, F]``, ``node_mask [MAX_N]``, ``edge_index [MAX_E, 2]``, ``edge_type [MAX_E]``,
``edge_mask [MAX_E]`` of the current graph. ``node_feats`` columns are named by
``env.unwrapped.node_feature_names``: the category one-hot, a ``goal`` flag (the node's category is
the target; tasks with a goal set it), the node position relative to the agent (``node_frame``,
default ``"egocentric"``: horizontal distance, bearing cos/sin in the heading frame, height relative
to the camera; ``"camera"`` and ``"world"`` are the other frames), the box extent, the state one-hot
(stable / appeared / missing) and ``log1p`` of the observation count (the README's "Observation"
section lists every column). ``info["scene_graph"]`` is the
:class:`~dsg_env.graph.scene_graph.SceneGraph` itself.

## Rewards

Task-defined (0 here).

## Termination

``Stop`` terminates (a task may let a failed ``Stop`` go on, as a training option); ``max_steps``
truncates. The episode contract: ``step`` after a
``terminated`` or ``truncated`` step raises ``gymnasium.error.ResetNeeded`` until ``reset``; an
action must be an integer in the action space (a bool such as ``True`` is refused); ``step`` or
``reset`` after ``close()`` raises ``gymnasium.error.ClosedEnvironmentError`` (``close`` itself may
be called again).

## Registered Configurations

See ``tasks/__init__.py`` (``DSG/ObjectSearch-v0``, ``DSG/MovedObjectSearch-v0``, ``DSG/ChangeQuery-v0``
and their room-kind variants); importing ``tasks`` registers them.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import asdict, dataclass, field, fields, replace

import gymnasium as gym
import numpy as np
from gymnasium import error, spaces
from gymnasium.utils import seeding

from dsg_env.envs.graph_sources import DSGSourceConfig, GraphSource, make_graph_source
from dsg_env.envs.map_cache import Walkthrough, default_cache_dir
from dsg_env.envs.navigation import NavGrid
from dsg_env.envs.noisy_graph import NoiseModel, episode_rng
from dsg_env.geometry import Frame, yaw_pitch_pose
from dsg_env.graph.encode import FRAMES, EncoderConfig, GraphEncoder, NodeTable
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState
from dsg_env.sim.backends import SIMULATORS, config_class, make_simulator
from dsg_env.sim.base import EmbodiedSimulator, scene_kind
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.scenes import FLOORPLANS_PER_KIND, ROOM_KINDS, floorplan_name

__all__ = ["ACTIONS", "CATEGORIES", "DynamicSceneEnv", "EnvConfig"]

ACTIONS: tuple[str, ...] = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop")
STOP = ACTIONS.index("Stop")
#: Every object category of the built-in catalogue (sorted): the goal index and the node one-hot.
CATEGORIES: tuple[str, ...] = tuple(sorted(cat.CATALOGUE))


#: navigation grids kept per env (:meth:`DynamicSceneEnv._nav_grid`). Measured reason: building one was ~12 ms
#: of a ~0.28 s oracle reset, and a kitchen run draws among 30 layouts (FLOORPLANS_PER_KIND).
NAV_CACHE_SIZE = 64

#: the simulator config fields the env sets itself (``EnvConfig.simulator_settings`` cannot)
ENV_SIM_FIELDS: tuple[str, ...] = ("width", "height", "fov", "rotate_step", "horizon_step")


@dataclass
class EnvConfig:
    """Settings of :class:`DynamicSceneEnv`.

    Attributes:
        scene: a FloorPlan name (``"FloorPlan1"``), a room kind (``"kitchen"``, ``"living_room"``,
            ``"bedroom"``, ``"bathroom"``: a FloorPlan of that kind is drawn per episode) or ``"any"``.
        random_layout: False: the FloorPlan's canonical layout; True: a seeded layout per episode.
        simulator: the :class:`~dsg_env.sim.base.EmbodiedSimulator` backend: ``"builtin"`` (offline,
            procedural rooms) or ``"ai2thor"`` (the real AI2-THOR build; needs ``pip install
            'dsg-env[thor]'`` and its Unity build; a seeded layout is ``InitialRandomSpawn``).
        simulator_settings: further fields of the backend's config (:func:`~dsg_env.sim.backends.config_class`),
            e.g. ``{"controller_kwargs": {"platform": "CloudRendering"}}`` for ``"ai2thor"`` on a
            headless machine or ``{"render_cache": 0}`` for ``"builtin"``; the camera fields come from
            ``width``, ``height`` and ``fov`` and cannot be set here.
        graph_source: ``oracle`` | ``noisy-oracle`` | ``dsg`` | ``dsg-single`` | ``dsg-noremove`` |
            ``dynamicgsg`` | ``conceptgraphs`` | ``stale`` | ``none`` (see :mod:`dsg_env.envs.graph_sources`).
        graph_noise: the ``noisy-oracle``'s :class:`~dsg_env.envs.noisy_graph.NoiseModel`, its dict, a
            ``dsg bench`` ``results.json`` path, or ``{"results": PATH, "method": M, "scale": K}``;
            None: the model's defaults (measured on the live ``dsg`` graphs). Ignored by other sources.
        graph_every: update the graph from every k-th agent frame.
        width, height, fov: observation size and vertical field of view (degrees).
        max_steps: truncation.
        num_moved: objects relocated after the walkthrough (None: uniform in [1, 10], Dyn-THOR).
        events: agent steps after which a further relocation of ``event_moved`` objects happens.
        event_moved: objects per extra event.
        random_start: start at a random reachable grid position and heading (else the simulator's).
        walkthrough_spacing: viewpoints of the walkthrough cover the reachable grid at this radius (m).
        walkthrough_horizon: camera pitch of the walkthrough (degrees, positive looks down).
        max_nodes, max_edges: graph encoding slots.
        node_frame: frame of the node positions in ``node_feats`` (``EncoderConfig.frame``):
            ``"egocentric"`` (distance, bearing, height from the agent; a policy steers by them),
            ``"camera"`` (3-D camera frame) or ``"world"`` (with ``pose`` the agent must subtract itself).
        max_depth: depth clip (m).
        dsg: settings of DSG-family sources: the ``DSGConfig`` tree they build from and whether
            they reason relations (:class:`DSGSourceConfig`; a dict such as ``{"map_width": 64,
            "map_height": 48}`` is read by :meth:`DSGSourceConfig.coerce`).
        info_graph: put the SceneGraph into ``info["scene_graph"]``.
        cache_dir: folder of the walkthrough map cache of DSG-family sources (default
            :func:`~dsg_env.envs.map_cache.default_cache_dir`: ``$DSG_CACHE_DIR``, else the user cache
            folder); None or ``""``: no cache, every reset maps its walkthrough again.
    """

    scene: str = "kitchen"
    random_layout: bool = False
    simulator: str = "builtin"
    simulator_settings: dict = field(default_factory=dict)
    graph_source: str = "dsg"
    graph_every: int = 5
    width: int = 96
    height: int = 96
    fov: float = 90.0
    max_steps: int = 500
    num_moved: int | None = 3
    events: tuple[int, ...] = ()
    event_moved: int = 1
    random_start: bool = True
    walkthrough_spacing: float = 1.5
    walkthrough_horizon: float = 30.0
    max_nodes: int = 64
    max_edges: int = 128
    node_frame: str = "egocentric"
    max_depth: float = 10.0
    dsg: DSGSourceConfig = field(default_factory=DSGSourceConfig)
    graph_noise: NoiseModel | dict | str | None = None
    info_graph: bool = True
    # a cold "dsg" reset maps the walkthrough (4-70 s on 2 cores); a warm one loads it (benchmarks/env_throughput.py)
    cache_dir: str | None = field(default_factory=default_cache_dir)

    def validate(self) -> EnvConfig:
        s = str(self.scene)
        if s not in ROOM_KINDS and s != "any":
            scene_kind(s)  # raises naming the bad scene
        if self.simulator not in SIMULATORS:
            raise ValueError(f"simulator must be one of {list(SIMULATORS)}, got {self.simulator!r}")
        if not isinstance(self.simulator_settings, dict):
            raise ValueError(f"simulator_settings must be a dict, got {type(self.simulator_settings).__name__}")
        cls = config_class(self.simulator)
        known = {f.name for f in fields(cls)} - set(ENV_SIM_FIELDS)
        bad = set(self.simulator_settings) - known
        if bad:
            raise ValueError(f"simulator_settings: {sorted(bad)} not settable fields of {cls.__name__}; "
                             f"known: {sorted(known)} (the camera comes from width/height/fov)")
        if int(self.graph_every) < 1:
            raise ValueError(f"graph_every must be >= 1, got {self.graph_every}")
        if int(self.max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.num_moved is not None and int(self.num_moved) < 0:
            raise ValueError(f"num_moved must be >= 0 or None, got {self.num_moved}")
        if any(int(e) < 1 for e in self.events):
            raise ValueError(f"events must be agent steps >= 1, got {self.events}")
        if self.node_frame not in FRAMES:
            raise ValueError(f"node_frame must be one of {list(FRAMES)}, got {self.node_frame!r}")
        if self.walkthrough_spacing <= 0:
            raise ValueError(f"walkthrough_spacing must be positive, got {self.walkthrough_spacing}")
        if self.graph_source == "noisy-oracle" or self.graph_noise is not None:
            self.graph_noise = NoiseModel.coerce(self.graph_noise)
        return self


def _config_from(config: EnvConfig | None, overrides: dict) -> EnvConfig:
    cfg = config or EnvConfig()
    names = {f.name for f in fields(EnvConfig)}
    bad = set(overrides) - names
    if bad:
        raise TypeError(f"unknown DynamicSceneEnv option(s) {sorted(bad)}; known: {sorted(names)}")
    if "dsg" in overrides:  # a DSGSourceConfig, a DSGConfig, or a dict (DSGSourceConfig.coerce)
        overrides = {**overrides, "dsg": DSGSourceConfig.coerce(overrides["dsg"])}
    if "events" in overrides:
        overrides = {**overrides, "events": tuple(int(e) for e in overrides["events"])}
    return replace(cfg, **overrides).validate()


class DynamicSceneEnv(gym.Env):
    """A changing room with a scene graph in the observation (see the module docstring).

    Args:
        config: :class:`EnvConfig`; keyword arguments override its fields
            (``DynamicSceneEnv(scene="FloorPlan1", graph_source="oracle")``).
        render_mode: None or ``"rgb_array"`` (frame beside a top-down map).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    #: tasks with a target category set this: the ``goal`` column of ``node_feats`` marks its nodes.
    has_goal = False

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, **overrides):
        self.config = _config_from(config, overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        c = self.config
        self.categories = CATEGORIES
        self.sim: EmbodiedSimulator = make_simulator(c.simulator, width=int(c.width), height=int(c.height),
                                                     fov=float(c.fov), rotate_step=30.0, horizon_step=30.0,
                                                     **c.simulator_settings)
        self.grid_size = self.sim.config.grid_size
        self.encoder = GraphEncoder(self.categories, c.max_nodes, c.max_edges,
                                    config=EncoderConfig(frame=str(c.node_frame)))
        #: the name of every ``node_feats`` column (:attr:`GraphEncoder.feature_names`).
        self.node_feature_names: tuple[str, ...] = self.encoder.feature_names
        self._graph: SceneGraph | None = None  # the graph the agent sees (set on reset)
        self._table: NodeTable | None = None  # the encoder's table of self._graph; None: stale
        self.source: GraphSource = make_graph_source(c.graph_source, c.dsg, c.cache_dir or None, c.graph_noise)
        H, W = int(c.height), int(c.width)
        #: action index -> name; tasks may append their own actions (handled by :meth:`_task_action`).
        self.action_names: tuple[str, ...] = ACTIONS
        self.action_space = spaces.Discrete(len(ACTIONS))
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, shape=(H, W, 3), dtype=np.uint8),
            "depth": spaces.Box(0.0, float(c.max_depth), shape=(H, W, 1), dtype=np.float32),
            "pose": spaces.Box(-100.0, 100.0, shape=(6,), dtype=np.float32),
            "goal": spaces.Discrete(len(self.categories)),
            **self.encoder.observation_space().spaces,
        })
        self.goal_index = 0
        self.nav: NavGrid | None = None
        self._nav_cache: OrderedDict[tuple, NavGrid] = OrderedDict()
        self.step_count = 0
        self._frame: Frame | None = None
        self._needs_reset = False
        self._closed = False

    # -- seeding helpers (all randomness from self.np_random) --------------------------------
    def _rand_int(self, low: int, high: int) -> int:
        """Uniform integer in ``[low, high)``."""
        return int(self.np_random.integers(low, high))

    def _rand_elem(self, seq):
        return seq[self._rand_int(0, len(seq))]

    def _rand_seed(self) -> int:
        return self._rand_int(0, 2**31 - 1)

    # -- episode -----------------------------------------------------------------------------
    def _choose_scene(self) -> str:
        s = str(self.config.scene)
        if s == "any":
            s = self._rand_elem(ROOM_KINDS)
        if s in ROOM_KINDS:
            return floorplan_name(s, self._rand_int(1, FLOORPLANS_PER_KIND + 1))
        return s

    def walkthrough_poses(self) -> list[np.ndarray]:
        """``T_wc`` poses of the walkthrough tour: farthest-point viewpoints covering the reachable
        grid at ``walkthrough_spacing``, visited nearest-neighbour first, ending at the layout's start
        (the simulator's start position: the tour is a function of the layout alone)."""
        xy = self.nav.xy
        start = self.nav.nearest(self._layout_start)
        chosen = [start]
        d = np.linalg.norm(xy - xy[start], axis=1)
        while d.max() > self.config.walkthrough_spacing:
            k = int(np.argmax(d))
            chosen.append(k)
            d = np.minimum(d, np.linalg.norm(xy - xy[k], axis=1))
        # nearest-neighbour tour from the start, then reversed so that it ends at the start
        tour, rest = [start], set(chosen[1:])
        while rest:
            last = xy[tour[-1]]
            k = min(rest, key=lambda i: (float(np.linalg.norm(xy[i] - last)), i))
            tour.append(k)
            rest.remove(k)
        z = self.sim.config.camera_z
        poses = []
        for k in tour[::-1]:
            for yaw in (0.0, 90.0, 180.0, 270.0):
                poses.append(yaw_pitch_pose([xy[k, 0], xy[k, 1], z], yaw, self.config.walkthrough_horizon))
        return poses

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if self._closed:
            raise error.ClosedEnvironmentError("reset() on a closed environment; make a new one")
        super().reset(seed=seed)
        self.source.rng = episode_rng(self.np_random)  # the noisy-oracle's draws; np_random is not advanced
        self._needs_reset = True  # until this reset has finished
        c = self.config
        self._load_layout(*self._draw_layout())
        if c.random_start:
            k = self._rand_int(0, len(self.nav))
            r = self.sim.teleport(self.nav.xy[k], yaw_deg=90.0 * self._rand_int(0, 4), horizon=0.0)
            if not r.success:
                raise RuntimeError(f"{self.scene_name}: teleport to a reachable start failed: {r.error_message}")
        # walkthrough: prior graph
        self.prior_objects = [o for o in self.sim.objects() if not o.structural]
        self._start_source()
        # relocation event
        n = c.num_moved
        self.relocations = self.sim.relocate(None if n is None else int(n), seed=self._rand_seed()) if n != 0 else []
        self.moved_ids = [r.object_id for r in self.relocations]
        self.sim.step("Pass")  # re-render the agent's view after the move
        self.source.begin_episode(self.sim, self.moved_ids)
        self.step_count = 0
        self.path_length = 0.0
        self.last_action_success = True
        self.trajectory = [self._agent_state()]
        self._frame = self.sim.frame()
        self.source.observe(self.sim, self._frame)
        self._set_graph(self.source.graph())
        self.goal_index = 0
        self._task_reset()
        self._needs_reset = False
        return self._obs(), self._info()

    def _draw_layout(self) -> tuple[str, int | None]:
        """The episode's (scene, layout seed) from ``np_random`` (the first draws of a reset)."""
        scene = self._choose_scene()
        return scene, (self._rand_seed() if self.config.random_layout else None)

    def _load_layout(self, scene: str, layout: int | None) -> None:
        self.scene_name = scene
        self.sim.reset(scene, layout)
        self.nav = self._nav_grid(self.sim.reachable_positions())
        self._layout_start = np.array(self.sim.agent_xy, np.float64)

    def _nav_grid(self, positions: np.ndarray) -> NavGrid:
        """The :class:`NavGrid` of ``positions``, kept per env keyed by the positions themselves
        (:data:`NAV_CACHE_SIZE`; a NavGrid never changes once built)."""
        p = np.ascontiguousarray(positions, dtype=np.float64)
        key = (float(self.grid_size), p.shape, p.tobytes())
        nav = self._nav_cache.get(key)
        if nav is None:
            nav = self._nav_cache[key] = NavGrid(p, self.grid_size)
            while len(self._nav_cache) > NAV_CACHE_SIZE:
                self._nav_cache.popitem(last=False)
        else:
            self._nav_cache.move_to_end(key)
        return nav

    def _start_source(self) -> None:
        """The walkthrough (rendered only if the source needs it and has no cached map) into the source."""
        frames = Walkthrough(self.sim, self.walkthrough_poses()) if self.source.renders_walkthrough else []
        self.source.start(self.sim, frames)
        self.walkthrough_graph = self.source.graph().copy()

    def layouts(self, n: int | None = None) -> list[tuple[str, int | None]]:
        """The (scene, layout seed) pairs episodes draw: every FloorPlan of ``scene`` in order when
        layouts are canonical (the first ``n``), else those of ``reset(seed=0..n-1)`` (n required)."""
        s = str(self.config.scene)
        if not self.config.random_layout:
            kinds = ROOM_KINDS if s == "any" else (s,) if s in ROOM_KINDS else ()
            out = [(floorplan_name(k, i), None) for k in kinds for i in range(1, FLOORPLANS_PER_KIND + 1)] if kinds \
                else [(s, None)]
            return out[:n] if n is not None else out
        if n is None:
            raise ValueError("random_layout=True draws a new layout per seed: say how many (n)")
        out, saved = [], (self._np_random, self._np_random_seed)
        try:
            for seed in range(int(n)):
                self._np_random, self._np_random_seed = seeding.np_random(seed)  # as reset(seed=seed) does
                out.append(self._draw_layout())
        finally:
            self._np_random, self._np_random_seed = saved
        return list(dict.fromkeys(out))

    def prepare_layout(self, scene: str, layout: int | None = None) -> str:
        """Map the walkthrough of one layout into the cache (nothing else of a reset); returns the
        source's ``cache_status`` (``hit``: it was there, ``miss``: mapped now, ``off``: no cache)."""
        if self._closed:
            raise error.ClosedEnvironmentError("prepare_layout() on a closed environment; make a new one")
        self._needs_reset = True  # the scene changed under any episode in progress
        self._load_layout(scene, layout)
        self._start_source()
        return getattr(self.source, "cache_status", "off")

    def _check_action(self, action) -> int:
        """The action as an int; raises ``ValueError`` for anything but an integer in the action space."""
        if isinstance(action, (bool, np.bool_)) or (isinstance(action, np.ndarray) and action.dtype == bool) \
                or not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {self.action_space.n}), got {action!r}")
        return int(action)

    def step(self, action):
        if self._closed:
            raise error.ClosedEnvironmentError("step() on a closed environment; make a new one")
        if self.nav is None:
            raise error.ResetNeeded("call reset() before step()")
        if self._needs_reset:
            raise error.ResetNeeded("the episode is over (terminated or truncated): call reset() before step()")
        a = self._check_action(action)
        name = self.action_names[a]
        self.step_count += 1
        if name == "Stop":
            self.last_action_success = True
        elif name not in ACTIONS:
            self.last_action_success = bool(self._task_action(name))
        else:
            r = self.sim.step(name)
            self.last_action_success = bool(r.success)
            if name == "MoveAhead" and r.success:
                self.path_length += self.grid_size
        if self.step_count in self.config.events:
            rel = self.sim.relocate(int(self.config.event_moved), seed=self._rand_seed())
            self.relocations.extend(rel)
            self.moved_ids = list(dict.fromkeys(self.moved_ids + [r.object_id for r in rel]))
            self.sim.step("Pass")
            self.source.set_moved(self.sim, self.moved_ids)
            self._on_event(rel)
        self._frame = self.sim.frame()
        if name in ACTIONS and name != "Stop" and self.step_count % self.config.graph_every == 0:
            self.source.observe(self.sim, self._frame)
            self._set_graph(self.source.graph())
        self.trajectory.append(self._agent_state())
        reward, terminated, extra = self._task_step(name)
        terminated = bool(terminated or (name == "Stop" and self._stop_ends_episode()))
        truncated = bool(not terminated and self.step_count >= self.config.max_steps)
        self._needs_reset = terminated or truncated
        info = self._info()
        info.update(extra)
        return self._obs(), float(reward), terminated, truncated, info

    # -- task hooks (override in tasks/) -----------------------------------------------------
    def _task_reset(self) -> None:
        """Choose the goal (set ``self.goal_index``) after the relocation; nothing here."""

    def _task_action(self, action_name: str) -> bool:
        """Carry out a task's own action (one of ``action_names`` beyond :data:`ACTIONS`); its success."""
        raise NotImplementedError(f"{type(self).__name__} has no action {action_name!r}")

    def _task_step(self, action_name: str) -> tuple[float, bool, dict]:
        """``(reward, terminated, info extras)`` after an action; reward 0, never terminates here."""
        return 0.0, False, {}

    def _on_event(self, relocations) -> None:
        """Called after an extra relocation event during the episode."""

    def _stop_ends_episode(self) -> bool:
        """Whether the ``Stop`` just taken terminates the episode (always, here; a task may let a
        failed ``Stop`` go on for training, see ``ObjectSearchEnv.failed_stop_ends``)."""
        return True

    # -- observation -------------------------------------------------------------------------
    def _agent_state(self) -> tuple[float, float, float, float]:
        return (float(self.sim.agent_xy[0]), float(self.sim.agent_xy[1]), float(self.sim.agent_yaw),
                float(self.sim.horizon))

    def pose_vector(self) -> np.ndarray:
        T = self.sim.camera_pose()
        yaw = np.deg2rad(self.sim.agent_yaw)
        return np.array([T[0, 3], T[1, 3], T[2, 3], np.cos(yaw), np.sin(yaw), np.deg2rad(self.sim.horizon)],
                        np.float32)

    def _set_graph(self, graph: SceneGraph) -> None:
        """The graph the agent sees from now on; its encoder table is rebuilt on the next observation
        unless the source handed back the same graph and never edits a graph in place
        (``GraphSource.fresh_graphs``)."""
        if graph is self._graph and self.source.fresh_graphs:
            return
        self._graph = graph
        self._table = None

    def _obs(self) -> dict:
        f = self._frame
        depth = np.clip(np.nan_to_num(f.depth, nan=0.0, posinf=0.0), 0.0, self.config.max_depth)
        obs = {"rgb": f.rgb.copy(), "depth": depth.astype(np.float32)[..., None], "pose": self.pose_vector(),
               "goal": int(self.goal_index)}
        if self._table is None:
            self._table = self.encoder.tabulate(self._graph)
        obs.update(self.encoder.encode(self._graph, f.T_wc, goal=self.goal_category if self.has_goal else None,
                                       table=self._table))
        return obs

    def _info(self) -> dict:
        info = {"scene": self.scene_name, "step": self.step_count, "last_action_success": self.last_action_success,
                "moved_ids": list(self.moved_ids), "path_length": self.path_length,
                "graph_source": self.config.graph_source}
        if self.config.info_graph:
            info["scene_graph"] = self._graph
        return info

    @property
    def scene_graph(self) -> SceneGraph:
        """The graph the agent sees now."""
        return self._graph

    @property
    def goal_category(self) -> str:
        return self.categories[self.goal_index]

    # -- ground truth for evaluation ---------------------------------------------------------
    def ground_truth_objects(self):
        """:class:`~dsg_env.eval.nodes.GTObject` list of now: current objects (``appeared`` when
        moved) plus the pre-relocation boxes of the moved objects as ``missing``."""
        from dsg_env.eval.nodes import GTObject

        moved = set(self.moved_ids)
        out = [GTObject(o.object_id, o.object_type, o.aabb, NodeState.APPEARED if o.object_id in moved else NodeState.STABLE)
               for o in self.sim.objects() if not o.structural]
        out += [GTObject(f"{o.object_id}#old", o.object_type, o.aabb, NodeState.MISSING)
                for o in self.prior_objects if o.object_id in moved]
        return out

    def graph_accuracy(self, graph: SceneGraph | None = None) -> dict:
        """Node precision / recall / F1 and MRR of ``graph`` (default: the agent's) against the
        ground truth of now, with :func:`dsg_env.eval.nodes.evaluate_nodes` (boxes, exact labels)."""
        from dsg_env.eval.nodes import evaluate_nodes, exact_label_similarity, pred_objects_from_graph

        m = evaluate_nodes(pred_objects_from_graph(graph if graph is not None else self._graph),
                           self.ground_truth_objects(), label_sim=exact_label_similarity)
        return m.to_dict(details=False)

    # -- rendering ---------------------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from dsg_env.envs.render import render_panel

        return render_panel(self)

    def close(self):
        if not self._closed:
            self._closed = True
            self.sim.close()

    def config_dict(self) -> dict:
        """The env's configuration; with a DSG-family source, ``dsg.dsg`` is the full DSG tree it runs."""
        d = asdict(self.config)
        if hasattr(self.source, "record"):
            d["dsg"]["dsg"] = self.source.record()
        return d
