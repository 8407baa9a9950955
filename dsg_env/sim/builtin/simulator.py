"""The built-in simulator: procedural rooms, ray-cast rendering, grid navigation, relocation.

Agent model (AI2-THOR-like): a disc of radius 0.2 m standing on the floor; its reported
position is the base at height ``agent_height`` (0.9 m, AI2-THOR's agent y on a floor at 0) and
the camera sits ``camera_height`` (0.675 m) above it. Moves go ``grid_size`` (0.25 m) along the
heading; a move whose swept disc would touch furniture or a wall fails with
``lastActionSuccess=False`` and an AI2-THOR-style ``errorMessage``; the agent stays put.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from dsg_env.geometry import AABB, Frame, project, unity_to_world, yaw_pitch_pose
from dsg_env.sim import relocation as reloc
from dsg_env.sim.base import EmbodiedSimulator, RoomInfo, SimConfig, SimObject, StepResult, scene_kind
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.renderer import CompiledScene, RenderConfig, Renderer
from dsg_env.sim.builtin.rooms import Scene, generate, yaw_matrix

__all__ = ["ActionError", "BuiltinConfig", "BuiltinSimulator", "instances_in", "OCC_RES"]

OCC_RES = 0.05


@dataclass
class BuiltinConfig(SimConfig):
    """Settings of the built-in simulator: the :class:`~dsg_env.sim.base.SimConfig` camera and agent
    (AI2-THOR defaults) and its own.

    Attributes:
        agent_radius: collision disc radius (m).
        shadows, depth_noise_std, depth_dropout, nthreads: :class:`RenderConfig` settings.
        render_cache: how many recent renders to keep, keyed by the exact camera pose (and scene
            version); a step that returns to a cached pose (failed move, rotating back) copies the
            stored frame instead of ray casting. Outputs are identical; 0 turns it off. Not used with
            depth noise/dropout (each render draws fresh noise).
        scene_cache: how many generated layouts to keep, keyed by (room kind, generation seed): a
            reset of a layout seen before copies the stored room (and reuses its occupancy grid and
            compiled geometry) instead of generating it again; the same room, bit for bit. 0 turns
            it off. Measured reason: generation was ~0.08 s of a ~0.28 s oracle env reset, and a
            kitchen training run resets the same 30 layouts thousands of times.
        frame_rgb: shade the agent's frames (``reset``, ``step``); False leaves their ``rgb`` black
            (depth and instances are the same; ``render_pose`` still shades when asked). For a
            consumer that never reads the agent's colours (PPO on the oracle graph: shading was
            ~0.5 ms of a ~3 ms env step, ``agents.ppo.train`` turns it off there).
    """

    agent_radius: float = 0.2
    shadows: bool = False
    depth_noise_std: float = 0.0
    depth_dropout: float = 0.0
    nthreads: int = 0
    render_cache: int = 16
    scene_cache: int = 32
    frame_rgb: bool = True

    def validate(self) -> BuiltinConfig:
        super().validate()
        if int(self.render_cache) < 0:
            raise ValueError(f"render_cache must be >= 0, got {self.render_cache}")
        if int(self.scene_cache) < 0:
            raise ValueError(f"scene_cache must be >= 0, got {self.scene_cache}")
        return self

    def render_config(self) -> RenderConfig:
        return RenderConfig(width=int(self.width), height=int(self.height), fov=float(self.fov), shadows=self.shadows,
                            depth_noise_std=self.depth_noise_std, depth_dropout=self.depth_dropout,
                            nthreads=self.nthreads)


class ActionError(Exception):
    """A failed action (becomes ``lastActionSuccess=False`` with this message).

    ``code`` is AI2-THOR's ``errorCode`` for it: ``InvalidAction`` (no such action),
    ``MissingArguments`` (a required argument is absent), ``InvalidArgument`` (an argument of the
    wrong type or form), ``LookUpCantExceedMax`` / ``LookDownCantExceedMin``, or None for an action
    that ran and failed (a collision, an unknown object id, a pose outside the room, a non-finite
    number, as AI2-THOR reports a failure raised inside the action).
    """

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        self.code = code


def _invalid(message: str) -> ActionError:
    return ActionError(message, "InvalidArgument")


def _missing(action: str, names) -> ActionError:
    """AI2-THOR's message for absent required arguments."""
    return ActionError(f"action: {action} is missing the following arguments: {','.join(names)}", "MissingArguments")


def _to_world_position(position, default_z: float) -> np.ndarray:
    """AI2-THOR Unity dict ``{x, y, z}`` or a world ``[2]`` / ``[3]`` array -> world ``[3]`` (finite)."""
    if isinstance(position, dict):
        if not all(k in position for k in "xyz"):
            raise _invalid(f"position must have keys x, y, z, got {sorted(position)}")
        try:
            p = unity_to_world(np.array([float(position[k]) for k in "xyz"]))
        except (TypeError, ValueError) as e:
            raise _invalid(f"position values must be numbers, got {position!r}") from e
    else:
        try:
            p = np.asarray(position, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as e:
            raise _invalid(f"position must be a dict {{x, y, z}} or a numeric array, got {position!r}") from e
        if p.size == 2:
            p = np.array([p[0], p[1], default_z])
    if p.size != 3:
        raise _invalid(f"position must be 3 numbers, got {position!r}")
    if not np.all(np.isfinite(p)):
        raise ActionError(f"position must be 3 finite numbers, got {position!r}")
    return p


def _int(name: str, value) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer, float, np.floating)) or (
            isinstance(value, (float, np.floating)) and not float(value).is_integer()):
        raise _invalid(f"{name} must be an integer, got {value!r}")
    return int(value)


def _rng(seed) -> np.random.Generator:
    s = _int("randomSeed", seed)
    if s < 0:
        raise ActionError(f"randomSeed must be >= 0, got {seed}")
    return np.random.default_rng(s)


def _unity_yaw(rotation) -> float:
    """AI2-THOR rotation (dict with y, or a number) -> world yaw degrees."""
    if isinstance(rotation, dict):
        y = rotation.get("y", 0.0)
    else:
        y = rotation
    try:
        y = float(y)
    except (TypeError, ValueError) as e:
        raise _invalid(f"rotation must be a number or a dict with 'y', got {rotation!r}") from e
    if not np.isfinite(y):
        raise ActionError(f"rotation must be finite, got {rotation!r}")
    return (90.0 - y) % 360.0


def _mesh_memo(scene: Scene) -> dict:
    """A ``copy.deepcopy`` memo that keeps the objects' meshes shared (they never change after generation)."""
    return {id(o.mesh): o.mesh for o in scene.objects}


def instances_in(frame: Frame) -> set[int]:
    """Instance ids (> 0) covering at least one pixel of ``frame`` (empty without an instance image)."""
    if frame.instance is None:
        return set()
    return {int(i) for i in np.flatnonzero(np.bincount(np.asarray(frame.instance).ravel())) if i > 0}


class BuiltinSimulator(EmbodiedSimulator):
    """Offline simulator of procedural AI2-THOR-like rooms.

    Args:
        config: :class:`BuiltinConfig`.
        scene: optional scene name to load right away.
        seed: optional seed for that scene.
    """

    ACTIONS = ("MoveAhead", "MoveBack", "MoveLeft", "MoveRight", "RotateLeft", "RotateRight", "LookUp", "LookDown",
               "Teleport", "TeleportFull", "GetReachablePositions", "Pass", "Done", "InitialRandomSpawn",
               "SetObjectPoses", "DisableObject", "RemoveFromScene", "CreateObject", "RelocateObject")

    def __init__(self, config: BuiltinConfig | None = None, scene: str | None = None, seed: int | None = None):
        self.config = (config or BuiltinConfig()).validate()
        self.renderer = Renderer(self.config.render_config())
        self.scene: Scene | None = None
        self.scene_name = ""
        self.seed: int | None = None
        self.agent_xy = np.zeros(2)
        self.agent_yaw = 0.0
        self.horizon = 0.0
        self._compiled: CompiledScene | None = None
        self._compiled_version = -1
        self._frame: Frame | None = None
        self._step_count = 0
        self._noise_rng = np.random.default_rng(0)
        self.last_relocations: list[reloc.Relocation] = []
        self._cache: OrderedDict[tuple, tuple] = OrderedDict()
        self._cache_cs: CompiledScene | None = None
        # (kind, gen_seed) -> [pristine Scene, occupancy, owner, clearance, reachable, CompiledScene | None]
        self._scenes: OrderedDict[tuple, list] = OrderedDict()
        self.render_cache_hits = 0
        self.render_cache_misses = 0
        if scene is not None:
            self.reset(scene, seed)

    # -- lifecycle --------------------------------------------------------------------------
    def reset(self, scene: str = "FloorPlan1", seed: int | None = None) -> Frame:
        """Load a built-in room for an AI2-THOR scene name.

        Args:
            scene: ``FloorPlan1..30`` / ``201..230`` / ``301..330`` / ``401..430``.
            seed: None for the scene's canonical layout; an integer for a different seeded layout
                of the same kind.
        """
        kind, n = scene_kind(scene)  # a bad name or seed fails here, before anything changes
        gen_seed = n if seed is None else int(n) * 100003 + int(seed) + 1
        saved = dict(self.__dict__)
        try:
            return self._load(scene, seed, kind, gen_seed)
        except BaseException:
            self.__dict__.clear()  # a failed load keeps the scene that was loaded before
            self.__dict__.update(saved)
            self._cache.clear()  # may hold renders of the scene that failed to load
            raise

    def _load(self, scene: str, seed: int | None, kind: str, gen_seed: int) -> Frame:
        key, size = (str(kind), int(gen_seed)), int(self.config.scene_cache)
        hit = self._scenes.get(key) if size > 0 else None
        # meshes are written only while a room is generated: the copies share them
        self.scene = generate(kind, gen_seed) if hit is None else copy.deepcopy(hit[0], _mesh_memo(hit[0]))
        self.scene_name = str(scene)
        self.seed = seed
        self._noise_rng = np.random.default_rng(gen_seed)
        self._step_count = 0
        self.last_relocations = []
        self._compiled_version = -1
        if hit is None:
            self._rebuild_occupancy()
            self._reachable = self._compute_reachable()
            if size > 0:
                hit = self._scenes[key] = [copy.deepcopy(self.scene, _mesh_memo(self.scene)), self._occ, self._owner, self._clear,
                                           self._reachable, None]
                while len(self._scenes) > size:
                    self._scenes.popitem(last=False)
        else:  # these arrays are replaced, never written in place, so the copies may share them
            self._scenes.move_to_end(key)
            self._occ, self._owner, self._clear, self._reachable = hit[1:5]
            if hit[5] is not None:  # the geometry compiled for this layout as generated
                self._compiled, self._compiled_scene_obj, self._compiled_version = hit[5], self.scene, self.scene.version
        start = self._choose_start(np.random.default_rng(gen_seed))
        self.agent_xy = start
        toward = np.rad2deg(np.arctan2(self.scene.depth / 2 - start[1], self.scene.width / 2 - start[0]))
        self.agent_yaw = float(round(toward / 90.0) * 90.0) % 360.0
        self.horizon = 0.0
        self._render()
        if hit is not None and hit[5] is None and self._compiled_version == hit[0].version:
            hit[5] = self._compiled
        return self._frame

    @property
    def scene_version(self) -> int:
        """Bumped by every object change of the loaded scene (-1 before the first reset)."""
        return -1 if self.scene is None else int(self.scene.version)

    def _require(self) -> Scene:
        if self.scene is None:
            raise RuntimeError("no scene loaded: call reset(scene) first")
        return self.scene

    # -- occupancy and reachability -----------------------------------------------------------
    def _rebuild_occupancy(self):
        sc = self._require()
        nx = int(np.ceil(sc.width / OCC_RES))
        ny = int(np.ceil(sc.depth / OCC_RES))
        occ = np.zeros((ny + 2, nx + 2), bool)  # one ring of border cells = walls
        owner = np.full(occ.shape, -1, np.int64)
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        walls = [i for i, o in enumerate(sc.objects) if o.object_type == "Wall"]
        owner[occ] = walls[0] if walls else -1
        for i, o in enumerate(sc.objects):
            if not o.enabled or o.category != "furniture":
                continue
            bb = o.aabb()
            if bb.min[2] > 1.8:
                continue
            j0 = int(np.floor(bb.min[0] / OCC_RES)) + 1
            j1 = int(np.ceil(bb.max[0] / OCC_RES)) + 1
            i0 = int(np.floor(bb.min[1] / OCC_RES)) + 1
            i1 = int(np.ceil(bb.max[1] / OCC_RES)) + 1
            occ[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)] = True
            owner[max(i0, 0):max(i1, 0), max(j0, 0):max(j1, 0)] = i
        # wall owners by side, for error messages
        for i in walls:
            bb = sc.objects[i].aabb()
            sel = np.zeros_like(occ)
            j0 = int(np.floor(bb.min[0] / OCC_RES)) + 1
            j1 = int(np.ceil(bb.max[0] / OCC_RES)) + 1
            i0 = int(np.floor(bb.min[1] / OCC_RES)) + 1
            i1 = int(np.ceil(bb.max[1] / OCC_RES)) + 1
            sel[max(i0, 0):max(i1, 1), max(j0, 0):max(j1, 1)] = True
            owner[sel & (owner == walls[0])] = i
        self._occ = occ
        self._owner = owner
        self._clear = ndimage.distance_transform_edt(~occ) * OCC_RES  # metres to the nearest occupied cell

    def clearance(self, xy) -> np.ndarray:
        """Distance (m) from world points ``[..., 2]`` to the nearest obstacle (0 outside the room)."""
        xy = np.asarray(xy, dtype=np.float64)
        j = np.floor(xy[..., 0] / OCC_RES).astype(np.int64) + 1
        i = np.floor(xy[..., 1] / OCC_RES).astype(np.int64) + 1
        inside = (i >= 0) & (i < self._occ.shape[0]) & (j >= 0) & (j < self._occ.shape[1])
        out = np.zeros(xy.shape[:-1])
        out[inside] = self._clear[i[inside], j[inside]]
        return out

    def _blocker(self, xy) -> str:
        """Id of the obstacle nearest to ``xy`` (for error messages)."""
        sc = self._require()
        j = int(np.clip(np.floor(xy[0] / OCC_RES) + 1, 0, self._occ.shape[1] - 1))
        i = int(np.clip(np.floor(xy[1] / OCC_RES) + 1, 0, self._occ.shape[0] - 1))
        ii, jj = np.nonzero(self._occ)
        k = int(np.argmin((ii - i) ** 2 + (jj - j) ** 2))
        idx = self._owner[ii[k], jj[k]]
        return sc.objects[idx].object_id if idx >= 0 else "Wall"

    def is_free(self, xy, margin: float = 0.0) -> bool:
        return bool(self.clearance(np.asarray(xy)[:2]) >= self.config.agent_radius + margin - 1e-9)

    def _compute_reachable(self) -> np.ndarray:
        sc = self._require()
        g = self.config.grid_size
        xs = np.arange(g, sc.width - 1e-6, g)
        ys = np.arange(g, sc.depth - 1e-6, g)
        X, Y = np.meshgrid(xs, ys)
        ok = self.clearance(np.stack([X, Y], -1)) >= self.config.agent_radius
        lab, n = ndimage.label(ok)
        if n == 0:
            raise RuntimeError(f"scene {self.scene_name}: no reachable positions (generation bug)")
        sizes = ndimage.sum(ok, lab, index=np.arange(1, n + 1))
        keep = lab == (1 + int(np.argmax(sizes)))
        pts = np.stack([X[keep], Y[keep]], -1)
        return pts

    def _choose_start(self, rng) -> np.ndarray:
        pts = self._reachable
        c = np.array([self.scene.width / 2, self.scene.depth / 2])
        d = np.linalg.norm(pts - c, axis=1)
        near = np.argsort(d)[: max(1, len(pts) // 4)]
        return pts[int(near[int(rng.integers(len(near)))])].copy()

    def reachable_positions(self) -> np.ndarray:
        """``[N, 3]`` world agent positions on the grid (z = ``agent_height``)."""
        p = self._reachable
        return np.concatenate([p, np.full((len(p), 1), self.config.agent_height)], axis=1)

    # -- camera -------------------------------------------------------------------------------
    def agent_position(self) -> np.ndarray:
        return np.array([self.agent_xy[0], self.agent_xy[1], self.config.agent_height])

    def camera_pose(self) -> np.ndarray:
        cam = self.agent_position() + np.array([0.0, 0.0, self.config.camera_height])
        return yaw_pitch_pose(cam, self.agent_yaw, self.horizon)

    def _compiled_scene(self) -> CompiledScene:
        sc = self._require()
        if self._compiled is None or self._compiled_version != sc.version or self._compiled_scene_obj is not sc:
            self._compiled = CompiledScene(sc)
            self._compiled_version = sc.version
            self._compiled_scene_obj = sc
        return self._compiled

    _compiled_scene_obj = None

    def render_pose(self, T_wc: np.ndarray, want_rgb: bool = True) -> Frame:
        """Render an arbitrary camera pose (does not move the agent)."""
        cs = self._compiled_scene()
        rgb, depth, inst = self._render_arrays(cs, T_wc, want_rgb)
        if rgb is None:
            rgb = np.zeros(depth.shape + (3,), np.uint8)
        ids = {o.instance_id: o.object_id for o in self.scene.objects if o.enabled}
        return Frame(rgb=rgb, depth=depth, K=self.renderer.K.copy(), T_wc=np.asarray(T_wc, np.float64), index=0,
                     instance=inst, instance_ids=ids, meta={"scene": self.scene_name, "kind": self.scene.kind})

    def instance_in_view(self, T_wc: np.ndarray, instance_id: int, box: AABB | None = None) -> bool:
        """Whether a render of pose ``T_wc`` (:meth:`render_pose`) has a pixel of ``instance_id``.
        With the instance's ``box`` (its world AABB: its mesh lies in it) only the pixels whose rays
        pass through the box's projection are cast; the answer is the full render's."""
        cs = self._compiled_scene()
        H, W = int(self.config.height), int(self.config.width)
        cols, rows = np.arange(W) + 0.5, np.arange(H) + 0.5
        sel_c, sel_r = np.arange(W), np.arange(H)
        T = np.asarray(T_wc, np.float64)
        if box is not None:
            uv, z = project(box.corners(), self.renderer.K, T)
            if (z > 1e-3).all():  # in front: its pixels lie in the bounding rectangle of its projection
                u, v = uv[:, 0], uv[:, 1]
                sel_c = np.flatnonzero((cols >= u.min() - 1.0) & (cols <= u.max() + 1.0))  # a pixel of slack
                sel_r = np.flatnonzero((rows >= v.min() - 1.0) & (rows <= v.max() + 1.0))
        if not len(sel_c) or not len(sel_r):
            return False
        pixels = (sel_r[:, None] * W + sel_c[None, :]).ravel()
        _, inst = self.renderer.render_pixels(cs, T, pixels)
        return bool(np.any(inst == int(instance_id)))

    def _render_arrays(self, cs: CompiledScene, T_wc, want_rgb: bool):
        c = self.config
        size = int(c.render_cache)
        if size == 0 or c.depth_noise_std > 0 or c.depth_dropout > 0:
            return self.renderer.render(cs, T_wc, self._noise_rng, want_rgb=want_rgb)
        if self._cache_cs is not cs:  # scene recompiled (objects moved, added, removed)
            self._cache.clear()
            self._cache_cs = cs
        key = (np.asarray(T_wc, np.float64).tobytes(), bool(want_rgb))
        hit = self._cache.get(key)
        if hit is None:
            self.render_cache_misses += 1
            hit = self.renderer.render(cs, T_wc, self._noise_rng, want_rgb=want_rgb)
            self._cache[key] = hit
            while len(self._cache) > size:
                self._cache.popitem(last=False)
        else:
            self.render_cache_hits += 1
            self._cache.move_to_end(key)
        return tuple(None if a is None else a.copy() for a in hit)  # callers may write into frames

    def _render(self) -> Frame:
        f = self.render_pose(self.camera_pose(), want_rgb=bool(self.config.frame_rgb))
        f.index = self._step_count
        f.meta.update({"agent_position": self.agent_position().tolist(), "agent_yaw_deg": self.agent_yaw,
                       "horizon_deg": self.horizon})
        self._frame = f
        return f

    def frame(self) -> Frame:
        if self._frame is None:
            raise RuntimeError("no frame yet: call reset(scene) first")
        return self._frame

    # -- actions ------------------------------------------------------------------------------
    def step(self, action: str, **kwargs) -> StepResult:
        """Run one action; failures never raise (they return ``success=False`` and a message).

        Supported: MoveAhead/Back/Left/Right (``moveMagnitude``), RotateLeft/Right (``degrees``),
        LookUp/LookDown (``degrees``), Teleport/TeleportFull (``position``: Unity dict or world
        array; ``rotation``: Unity dict/number, or ``yaw_deg`` world; ``horizon``),
        GetReachablePositions, Pass/Done, InitialRandomSpawn (``randomSeed``, ``numObjects``,
        ``excludedObjectIds``, ``excludedReceptacles``), SetObjectPoses (``objectPoses``),
        DisableObject/RemoveFromScene (``objectId``), CreateObject (``objectType``,
        ``receptacleObjectId``, ``randomSeed``), RelocateObject (``objectId``,
        ``receptacleObjectId``, ``randomSeed``).
        """
        self._require()
        self._step_count += 1
        ret = None
        try:
            if not isinstance(action, str) or action not in self.ACTIONS:
                raise ActionError(f"Invalid action: {action!r}. Valid actions: {list(self.ACTIONS)}", "InvalidAction")
            ret = getattr(self, f"_a_{action}")(**kwargs)
            ok, msg, code = True, "", None
        except ActionError as e:
            ok, msg, code = False, str(e), e.code
        except TypeError as e:  # unexpected keyword arguments
            ok, msg, code = False, f"{action}: bad arguments ({e})", "InvalidArgument"
        self._render()
        self.last_action, self.last_success, self.last_error = action, ok, msg
        return StepResult(ok, msg, self._frame, ret, code)

    last_action, last_success, last_error = "Initialize", True, ""

    def _move(self, heading_deg: float, magnitude: float | None):
        try:
            m = self.config.grid_size if magnitude is None else float(magnitude)
        except (TypeError, ValueError) as e:
            raise _invalid(f"moveMagnitude must be a number, got {magnitude!r}") from e
        if not np.isfinite(m) or m <= 0:
            raise ActionError(f"moveMagnitude must be positive, got {magnitude}")
        a = np.deg2rad(heading_deg)
        d = np.array([np.cos(a), np.sin(a)])
        # the walls enclose the room: a move longer than its diagonal collides on the way, so the
        # swept path is sampled (every 2 cm) only that far, however large moveMagnitude is
        sc = self._require()
        length = min(m, float(np.hypot(sc.width, sc.depth)) + 4 * OCC_RES)
        ts = np.linspace(0, 1, max(2, int(np.ceil(length / 0.02)) + 1))
        pts = self.agent_xy[None] + ts[:, None] * length * d[None]
        clear = self.clearance(pts)
        bad = clear < self.config.agent_radius - 1e-9
        if bad.any() or length < m:
            k = int(np.argmax(bad)) if bad.any() else len(pts) - 1
            raise ActionError(f"Collided with: {self._blocker(pts[k])}")
        self.agent_xy = pts[-1].copy()

    def _a_MoveAhead(self, moveMagnitude=None, **_):
        self._move(self.agent_yaw, moveMagnitude)

    def _a_MoveBack(self, moveMagnitude=None, **_):
        self._move(self.agent_yaw + 180.0, moveMagnitude)

    def _a_MoveLeft(self, moveMagnitude=None, **_):
        self._move(self.agent_yaw + 90.0, moveMagnitude)

    def _a_MoveRight(self, moveMagnitude=None, **_):
        self._move(self.agent_yaw - 90.0, moveMagnitude)

    def _deg(self, degrees, default):
        d = default if degrees is None else degrees
        try:
            d = float(d)
        except (TypeError, ValueError) as e:
            raise _invalid(f"degrees must be a number, got {degrees!r}") from e
        if not np.isfinite(d):
            raise ActionError(f"degrees must be finite, got {degrees!r}")
        return d

    def _a_RotateLeft(self, degrees=None, **_):
        self.agent_yaw = (self.agent_yaw + self._deg(degrees, self.config.rotate_step)) % 360.0

    def _a_RotateRight(self, degrees=None, **_):
        self.agent_yaw = (self.agent_yaw - self._deg(degrees, self.config.rotate_step)) % 360.0

    def _look(self, delta):
        h = self.horizon + delta
        if h < self.config.min_horizon - 1e-6 or h > self.config.max_horizon + 1e-6:
            raise ActionError(f"can't look beyond the horizon limits [{self.config.min_horizon}, "
                              f"{self.config.max_horizon}]: requested {h}",
                              "LookUpCantExceedMax" if delta < 0 else "LookDownCantExceedMin")
        self.horizon = float(h)

    def _a_LookUp(self, degrees=None, **_):
        self._look(-self._deg(degrees, self.config.horizon_step))

    def _a_LookDown(self, degrees=None, **_):
        self._look(self._deg(degrees, self.config.horizon_step))

    def _a_Teleport(self, position=None, rotation=None, horizon=None, yaw_deg=None, standing=True, **_):
        xy = self.agent_xy if position is None else _to_world_position(position, self.config.agent_height)[:2]
        sc = self._require()
        if not (0.0 < xy[0] < sc.width and 0.0 < xy[1] < sc.depth):
            raise ActionError(f"Teleport failed: position {np.round(xy, 3).tolist()} is outside the room")
        if not self.is_free(xy):
            raise ActionError(f"Teleport failed: agent would collide with {self._blocker(xy)} at "
                              f"{np.round(xy, 3).tolist()}")
        if horizon is not None:
            h = self._deg(horizon, 0.0)
            if h < self.config.min_horizon - 1e-6 or h > self.config.max_horizon + 1e-6:
                raise ActionError(f"Teleport failed: horizon {h} outside [{self.config.min_horizon}, "
                                  f"{self.config.max_horizon}]")
            self.horizon = h
        if yaw_deg is not None:
            self.agent_yaw = self._deg(yaw_deg, 0.0) % 360.0
        elif rotation is not None:
            self.agent_yaw = _unity_yaw(rotation)
        self.agent_xy = np.asarray(xy, dtype=np.float64).copy()

    def _a_TeleportFull(self, position=None, rotation=None, horizon=None, standing=True, yaw_deg=None, **_):
        missing = [n for n, v in (("position", position), ("rotation", yaw_deg if rotation is None else rotation),
                                  ("horizon", horizon)) if v is None]
        if missing:
            raise _missing("TeleportFull", missing)  # it requires position, rotation and horizon
        self._a_Teleport(position=position, rotation=rotation, horizon=horizon, yaw_deg=yaw_deg)

    def _a_GetReachablePositions(self, **_):
        p = self.reachable_positions()
        return [{"x": float(x), "y": float(z), "z": float(y)} for x, y, z in p]

    def _a_Pass(self, **_):
        return None

    def _a_Done(self, **_):
        return None

    # -- object actions -----------------------------------------------------------------------
    def _obj(self, object_id, action: str = "", name: str = "objectId"):
        if object_id is None and action:
            raise _missing(action, [name])
        if not isinstance(object_id, str):
            raise _invalid(f"{name} must be a string, got {object_id!r}")
        try:
            o = self.scene.get(object_id)
        except KeyError as e:
            raise ActionError(f"Object ID {object_id} appears to be invalid.") from e
        if not o.enabled:
            raise ActionError(f"Object ID {object_id} appears to be invalid (it was disabled).")
        return o

    def _a_InitialRandomSpawn(self, randomSeed=0, numObjects=None, excludedObjectIds=(), excludedReceptacles=(),
                              **_):
        numObjects = None if numObjects is None else _int("numObjects", numObjects)
        if numObjects is not None and numObjects < 0:
            raise ActionError(f"numObjects must be >= 0, got {numObjects}")
        rng = _rng(randomSeed)
        rel = reloc.relocate_random(self.scene, rng, numObjects,
                                    reachable_xy=self._reachable, exclude_ids=excludedObjectIds or (),
                                    exclude_receptacle_types=excludedReceptacles or ())
        self.last_relocations = rel
        return [r.to_dict() for r in rel]

    def _a_RelocateObject(self, objectId=None, receptacleObjectId=None, randomSeed=0, **_):
        o = self._obj(objectId, "RelocateObject")
        if receptacleObjectId is not None:
            self._obj(receptacleObjectId, name="receptacleObjectId")
        try:
            r = reloc.relocate_object(self.scene, o.object_id, _rng(randomSeed),
                                      receptacle_id=receptacleObjectId, reachable_xy=self._reachable)
        except ValueError as e:
            raise ActionError(str(e)) from e
        if r is None:
            raise ActionError(f"No valid placement found for {objectId}")
        self.last_relocations = [r]
        return r.to_dict()

    def _a_DisableObject(self, objectId=None, **_):
        o = self._obj(objectId, "DisableObject")
        try:
            reloc.remove_object(self.scene, o.object_id)
        except ValueError as e:
            raise ActionError(str(e)) from e
        if o.category == "furniture":
            self._rebuild_occupancy()

    _a_RemoveFromScene = _a_DisableObject

    def _a_CreateObject(self, objectType=None, receptacleObjectId=None, randomSeed=0, **_):
        if objectType is None:
            raise _missing("CreateObject", ["objectType"])
        if not isinstance(objectType, str):
            raise _invalid(f"objectType must be a string, got {objectType!r}")
        if receptacleObjectId is not None:
            self._obj(receptacleObjectId, name="receptacleObjectId")
        try:
            o = reloc.add_object(self.scene, objectType, _rng(randomSeed),
                                 receptacle_id=receptacleObjectId, reachable_xy=self._reachable)
        except ValueError as e:
            raise ActionError(str(e)) from e
        if o is None:
            raise ActionError(f"No free surface found for a new {objectType}")
        return o.object_id

    def _a_SetObjectPoses(self, objectPoses=None, **_):
        if objectPoses is None:
            raise _missing("SetObjectPoses", ["objectPoses"])
        if not isinstance(objectPoses, (list, tuple)):
            raise _invalid("SetObjectPoses requires objectPoses: a list of {objectId|objectName, position, rotation}")
        staged = []
        for k, p in enumerate(objectPoses):
            if not isinstance(p, dict):
                raise _invalid(f"objectPoses[{k}] must be a dict")
            oid = p.get("objectId", p.get("objectName"))
            o = self._obj(oid, name=f"objectPoses[{k}].objectName")
            if o.category != "small":
                raise ActionError(f"SetObjectPoses: {oid} is not a pickupable object")
            if "position" not in p:
                raise _invalid(f"objectPoses[{k}] has no position")
            center = _to_world_position(p["position"], 0.0)
            if "yaw_deg" in p:
                yaw = self._deg(p["yaw_deg"], 0.0) % 360.0
            else:
                yaw = _unity_yaw(p["rotation"]) if "rotation" in p else o.yaw
            sc = self.scene
            room = np.array([sc.width, sc.depth, sc.height])
            if np.any(center < 0.0) or np.any(center > room):
                raise ActionError(f"SetObjectPoses: objectPoses[{k}] position {np.round(center, 3).tolist()} (world) "
                                  f"is outside the room [0, {sc.width:.2f}] x [0, {sc.depth:.2f}] x [0, {sc.height:.2f}]")
            lo, hi = o.mesh.bounds()
            pos = center - yaw_matrix(yaw) @ ((lo + hi) / 2)
            rec, z, inside = reloc.support_below(self.scene, o, pos, yaw)
            v = o.mesh.vertices @ yaw_matrix(yaw).T + pos
            if np.any(v[:, :2].min(0) < -0.01) or np.any(v[:, :2].max(0) > room[:2] + 0.01):
                raise ActionError(f"SetObjectPoses: {oid} at {np.round(center, 3).tolist()} (world) would stick "
                                  "out of the room")
            pos[2] += z - v[:, 2].min()  # rest on the support below (no floating)
            staged.append((o, pos, yaw, rec, inside))
        moved = []
        for o, pos, yaw, rec, inside in staged:
            old = o.center()
            o.set_pose(pos, yaw)
            o.parent = rec.object_id if rec is not None else self._floor_id()
            o.parent_inside = bool(inside)
            moved.append({"objectId": o.object_id, "oldPosition": old.tolist(), "newPosition": o.center().tolist(),
                          "toReceptacle": o.parent})
        self.scene.version += 1
        return moved

    def _floor_id(self) -> str:
        return next(o.object_id for o in self.scene.objects if o.object_type == "Floor")

    # -- ground truth -------------------------------------------------------------------------
    def static_truth(self) -> list[tuple[SimObject, float]]:
        """Ground truth of every enabled object but its visibility, with half its box's largest side.

        Cached per scene version; an object that did not change (pose, support, what rests on it)
        keeps its entry across versions, so its box and centre are computed once per pose. The
        entries are shared: copy before changing one. ``visible`` is False in them.
        """
        sc = self._require()
        if self._truth_key == (id(sc), sc.version):
            return self._truth
        children: dict[str, list[str]] = {}
        for o in sc.objects:
            if o.enabled and o.parent is not None:
                children.setdefault(o.parent, []).append(o.object_id)
        floor = self._floor_id()
        top = [c.object_id for c in sc.objects if c.enabled and c.category == "furniture" and c.parent is None]
        old = self._truth_by_object if self._truth_key[0] == id(sc) else {}
        by_object, out = {}, []
        for o in sc.objects:
            if not o.enabled:
                continue
            rec = children.get(o.object_id, []) if o.object_type != "Floor" else top
            fp = (o.pos.tobytes(), o.yaw, o.parent, o.parent_inside, tuple(rec))
            hit = old.get(o.object_id)
            if hit is not None and hit[0] is o and hit[1] == fp:
                entry = hit[2]
            else:
                sp = cat.CATALOGUE.get(o.object_type)
                structural = o.category == "structural"
                parent = [o.parent] if o.parent is not None else ([] if structural else [floor])
                bb = o.aabb()
                entry = (SimObject(
                    object_id=o.object_id, object_type=o.object_type, instance_id=o.instance_id, position=o.center(),
                    yaw_deg=o.yaw, aabb=bb, parent_receptacles=parent, receptacle_object_ids=list(rec),
                    pickupable=bool(sp.pickupable) if sp else False, moveable=bool(sp.moveable) if sp else False,
                    receptacle=bool(sp.receptacle) if sp else o.object_type == "Floor", visible=False,
                    inside=bool(o.parent_inside), structural=structural), 0.5 * float(np.max(bb.size)))
            by_object[o.object_id] = (o, fp, entry)
            out.append(entry)
        self._truth, self._truth_by_object, self._truth_key = out, by_object, (id(sc), sc.version)
        return out

    _truth_key: tuple = (None, None)

    def visible_instances(self) -> set[int]:
        """Instance ids (> 0) covering at least one pixel of the current frame."""
        f = self._frame
        if f is None:
            return set()
        if self._visible_frame is not f:
            self._visible, self._visible_frame = instances_in(f), f
        return self._visible

    _visible_frame = None

    def objects(self) -> list[SimObject]:
        visible_ids = self.visible_instances()
        cam = self.camera_pose()[:3, 3]
        vd = self.config.visibility_distance
        out = []
        for t, half in self.static_truth():
            d = t.position - cam
            vis = t.instance_id in visible_ids and (t.structural or math.sqrt(d.dot(d)) <= vd + half)
            out.append(replace(t, position=t.position.copy(), parent_receptacles=list(t.parent_receptacles),
                               receptacle_object_ids=list(t.receptacle_object_ids), visible=bool(vis)))
        return out

    def set_object_poses(self, poses: list[dict]) -> StepResult:
        return self.step("SetObjectPoses", objectPoses=poses)

    def teleport(self, xy, yaw_deg: float | None = None, horizon: float | None = None) -> StepResult:
        return self.step("Teleport", position=np.asarray(xy, np.float64)[:2], yaw_deg=yaw_deg, horizon=horizon)

    def relocate(self, n: int | None = None, seed: int = 0) -> list[reloc.Relocation]:
        """Random relocation event (InitialRandomSpawn-like) of up to ``n`` objects; returns the moves."""
        r = self.step("InitialRandomSpawn", randomSeed=seed, numObjects=n)
        if not r.success:
            raise ValueError(r.error_message)
        return list(self.last_relocations)

    def remove_object(self, object_id: str) -> StepResult:
        return self.step("DisableObject", objectId=object_id)

    def add_object(self, object_type: str, receptacle_id: str | None = None, seed: int = 0) -> StepResult:
        return self.step("CreateObject", objectType=object_type, receptacleObjectId=receptacle_id, randomSeed=seed)

    def object_points(self, object_id: str, n: int = 256, seed: int = 0) -> np.ndarray:
        sc = self._require()
        if int(n) <= 0:
            raise ValueError(f"number of points must be positive, got {n}")
        o = sc.get(object_id)
        v = o.world_vertices()
        tri = v[o.mesh.triangles]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        rng = np.random.default_rng(seed)
        k = rng.choice(len(tri), size=int(n), p=area / area.sum())
        r1, r2 = rng.random(int(n)), rng.random(int(n))
        s = np.sqrt(r1)
        a, b, c = 1 - s, s * (1 - r2), s * r2
        t = tri[k]
        return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]

    def room_info(self) -> RoomInfo:
        sc = self._require()
        recs = [o.object_id for o in sc.objects if o.enabled and o.category == "furniture" and o.surfaces]
        return RoomInfo(kind=sc.kind, bounds=sc.bounds(), receptacles=recs, occupancy=self._occ[1:-1, 1:-1].copy(),
                        occupancy_origin=np.array([0.0, 0.0]), occupancy_resolution=OCC_RES)

    def with_config(self, **changes) -> BuiltinSimulator:
        """A new simulator with changed settings, on the same scene name and seed."""
        sim = BuiltinSimulator(replace(self.config, **changes))
        if self.scene is not None:
            sim.reset(self.scene_name, self.seed)
        return sim

    def scene_aabb(self) -> AABB:
        return self._require().bounds()
