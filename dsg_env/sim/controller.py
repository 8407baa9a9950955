"""AI2-THOR-compatible facade over the built-in simulator.

``Controller(scene="FloorPlan1", width=300, height=300, fieldOfView=90, renderDepthImage=True,
renderInstanceSegmentation=True, gridSize=0.25, rotateStepDegrees=90)`` behaves like
``ai2thor.controller.Controller`` for navigation and relocation: ``step(action="MoveAhead")``
and ``reset(scene=...)`` return an :class:`Event` whose ``metadata`` follows AI2-THOR's schema in
AI2-THOR's own Unity coordinates (left-handed, y up), so code written for AI2-THOR runs on it.
An event builds its ``metadata`` on first access, from the state of its own step; the object
dicts are cached per scene version (an object's boxes are computed once per pose), so a step
costs about what the simulator's own step costs.

Failed actions follow ``ai2thor.controller.Controller.step`` (ai2thor 5.0): ``metadata["errorCode"]``
is AI2-THOR's code (None on success and for an action that ran and failed, such as a collision;
``InvalidAction``, ``MissingArguments``, ``InvalidArgument``, ``LookUpCantExceedMax``, ...
otherwise); ``step`` raises ``ValueError(errorMessage)`` for the codes in :data:`RAISING_ERROR_CODES`
and, called with ``raise_for_failure=True``, ``RuntimeError(errorMessage)`` for any other failure.
``Controller(..., lenient=True)`` never raises the ``ValueError``: every failure is only reported
in the event (``raise_for_failure=True`` still raises).

Differences from AI2-THOR (documented, deliberate): ``SetObjectPoses`` moves only the objects it
lists (AI2-THOR removes unlisted pickupables); ``InitialRandomSpawn`` relocates up to
``numObjects`` (default: a random count in 1..10) objects instead of all of them; arguments of the
wrong type (``degrees="a lot"``) fail with ``InvalidArgument`` where Unity may coerce them; the
built-in simulator has no overloaded actions, so ``AmbiguousAction`` never occurs.
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections.abc import Callable

import numpy as np
from scipy import ndimage

from dsg_env.geometry import Frame, world_to_unity
from dsg_env.sim.base import SimObject
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator, instances_in

__all__ = ["Controller", "Event", "object_color", "RAISING_ERROR_CODES"]

# Constructor parameters of ai2thor.controller.Controller that the built-in simulator accepts and ignores.
_IGNORED_INIT = {"agentMode", "visibilityScheme", "snapToGrid", "platform", "local_executable_path", "quality",
                 "headless", "commit_id", "branch", "server_class", "x_display", "gpu_device", "makeAgentsVisible",
                 "renderSemanticSegmentation", "renderNormalsImage", "renderFlowImage", "continuous",
                 "agentCount", "download_only", "include_private_scenes", "start_unity", "port", "host",
                 "server_timeout", "server_start_timeout", "fullscreen", "action_hook_runner", "massThreshold",
                 "fastActionEmit", "autoSimulation", "antiAliasing", "scene_kwargs"}

# errorCodes for which ai2thor.controller.Controller.step raises ValueError(errorMessage) (ai2thor 5.0)
RAISING_ERROR_CODES = ("InvalidAction", "MissingArguments", "AmbiguousAction", "InvalidArgument")


def _v(p) -> dict:
    p = np.asarray(p, dtype=np.float64)
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _unity(p) -> dict:
    return _v(world_to_unity(np.asarray(p, dtype=np.float64)))


def _box_dict(lo_w, hi_w) -> dict:
    """AI2-THOR ``axisAlignedBoundingBox`` (Unity) of a world box."""
    lo_u, hi_u = world_to_unity(lo_w), world_to_unity(hi_w)
    lo, hi = np.minimum(lo_u, hi_u), np.maximum(lo_u, hi_u)
    corners = [[float(x), float(y), float(z)] for x in (hi[0], lo[0]) for y in (hi[1], lo[1]) for z in (hi[2], lo[2])]
    return {"center": _v((lo + hi) / 2), "cornerPoints": corners, "size": _v(hi - lo)}


def _color_maps(colors: list[dict]) -> tuple[dict, dict]:
    """``(object_id_to_color, color_to_object_id)`` of a metadata ``colors`` list."""
    to_color, to_id = {}, {}
    for c in colors:
        to_color[c["name"]] = tuple(c["color"])
        to_id[tuple(c["color"])] = c["name"]
    return to_color, to_id


def object_color(object_id: str) -> tuple[int, int, int]:
    """Deterministic segmentation colour of an object id (AI2-THOR-style ``object_id_to_color``)."""
    h = hashlib.md5(object_id.encode()).digest()
    return int(h[0]), int(h[1]), int(h[2])


class Event:
    """One AI2-THOR-like event.

    Attributes:
        metadata: AI2-THOR metadata dict (Unity coordinates).
        frame: ``[H, W, 3]`` uint8 RGB.
        depth_frame: ``[H, W]`` float32 metres (None unless ``renderDepthImage``).
        instance_segmentation_frame: ``[H, W, 3]`` uint8 colours (None unless ``renderInstanceSegmentation``).
        instance_masks: ``{objectId: [H, W] bool}``.
        instance_detections2D: ``{objectId: (x1, y1, x2, y2)}`` pixel boxes (inclusive).
        object_id_to_color / color_to_object_id: segmentation colours.
        sim_frame: the project's :class:`~dsg_env.geometry.Frame` (world z up, instance ids).

    ``metadata`` (when given as a builder) and the instance outputs are computed on first access.
    """

    @functools.cached_property
    def metadata(self) -> dict:
        return self._build_metadata()

    def __init__(self, metadata: dict | Callable[[], dict], sim_frame: Frame, depth: bool, instances: bool,
                 colors: tuple[dict, dict] | None = None):
        if callable(metadata):
            self._build_metadata = metadata
        else:
            self.metadata = metadata
        self.sim_frame = sim_frame
        self.frame = sim_frame.rgb
        self.depth_frame = sim_frame.depth if depth else None
        if colors is None:
            colors = _color_maps(metadata["colors"])
        self.object_id_to_color: dict[str, tuple[int, int, int]] = dict(colors[0])
        self.color_to_object_id: dict[tuple[int, int, int], str] = dict(colors[1])
        self._instances = bool(instances) and sim_frame.instance is not None

    @functools.cached_property
    def _instance_ids(self) -> list[tuple[int, str]]:
        """``(instance id, objectId)`` of the instances in the frame, ascending."""
        f = self.sim_frame
        return [(int(i), f.instance_ids[int(i)]) for i in np.flatnonzero(np.bincount(f.instance.ravel()))
                if i != 0 and int(i) in f.instance_ids]

    @functools.cached_property
    def instance_segmentation_frame(self) -> np.ndarray | None:
        if not self._instances:
            return None
        inst = self.sim_frame.instance
        lut = np.zeros((int(inst.max()) + 1, 3), np.uint8)
        for i, oid in self._instance_ids:
            lut[i] = self.object_id_to_color.get(oid, object_color(oid))
        return lut[inst]

    @functools.cached_property
    def instance_masks(self) -> dict[str, np.ndarray]:
        inst = self.sim_frame.instance
        return {oid: inst == i for i, oid in self._instance_ids} if self._instances else {}

    @functools.cached_property
    def instance_detections2D(self) -> dict[str, tuple[int, int, int, int]]:
        if not self._instances:
            return {}
        boxes = ndimage.find_objects(self.sim_frame.instance)
        out = {}
        for i, oid in self._instance_ids:
            rows, cols = boxes[i - 1]
            out[oid] = (int(cols.start), int(rows.start), int(cols.stop) - 1, int(rows.stop) - 1)
        return out

    @property
    def cv2img(self) -> np.ndarray:
        """BGR copy of ``frame`` (as AI2-THOR's ``Event.cv2img``)."""
        return self.frame[..., ::-1].copy()

    def get_object(self, object_id: str) -> dict | None:
        for o in self.metadata["objects"]:
            if o["objectId"] == object_id:
                return o
        return None

    def __repr__(self) -> str:
        m = self.metadata
        return (f"<Event lastAction={m['lastAction']} lastActionSuccess={m['lastActionSuccess']} "
                f"errorMessage={m['errorMessage']!r}>")


class Controller:
    """Drop-in subset of ``ai2thor.controller.Controller`` on the built-in simulator.

    Args:
        scene: scene name (``FloorPlan1..30``, ``201..230``, ``301..330``, ``401..430``).
        width, height: image size (> 0).
        fieldOfView: vertical FOV in degrees, in (0, 180).
        renderDepthImage, renderInstanceSegmentation: fill ``depth_frame`` / instance outputs.
        gridSize: move step in metres.
        rotateStepDegrees: RotateLeft/Right default.
        visibilityDistance: distance for the ``visible`` flag.
        seed: layout seed for the built-in rooms (None = the scene's canonical layout).
        shadows: ray-cast shadows (slower).
        lenient: report every failed action in the event only, never raising AI2-THOR's
            ``ValueError`` for an invalid action or argument (``raise_for_failure`` still raises).
        **kwargs: other AI2-THOR constructor parameters are accepted and ignored.
    """

    def __init__(self, scene: str = "FloorPlan1", width: int = 300, height: int = 300, fieldOfView: float = 90.0,
                 renderDepthImage: bool = False, renderInstanceSegmentation: bool = False, gridSize: float = 0.25,
                 rotateStepDegrees: float = 90.0, visibilityDistance: float = 1.5, seed: int | None = None,
                 shadows: bool = False, lenient: bool = False, **kwargs):
        unknown = set(kwargs) - _IGNORED_INIT
        if unknown:
            raise TypeError(f"Controller got unknown parameters {sorted(unknown)}")
        self._init = dict(width=width, height=height, fieldOfView=fieldOfView, renderDepthImage=renderDepthImage,
                          renderInstanceSegmentation=renderInstanceSegmentation, gridSize=gridSize,
                          rotateStepDegrees=rotateStepDegrees, visibilityDistance=visibilityDistance, shadows=shadows)
        self.simulator: BuiltinSimulator | None = None
        self.last_event: Event | None = None
        self._seed = seed
        self.lenient = bool(lenient)
        self._t0 = time.perf_counter()
        self.reset(scene=scene)

    def _make_sim(self, p: dict):
        cfg = BuiltinConfig(width=int(p["width"]), height=int(p["height"]), fov=float(p["fieldOfView"]),
                            grid_size=float(p["gridSize"]), rotate_step=float(p["rotateStepDegrees"]),
                            visibility_distance=float(p["visibilityDistance"]), shadows=bool(p["shadows"]))
        return BuiltinSimulator(cfg)

    def reset(self, scene: str | None = None, seed: int | None = None, **init_params) -> Event:
        """(Re)load a scene, optionally changing constructor parameters; returns the Initialize event.

        A bad scene name, seed or parameter raises before anything changes: the loaded scene stays.
        """
        bad = set(init_params) - set(self._init) - _IGNORED_INIT
        if bad:
            raise TypeError(f"reset got unknown parameters {sorted(bad)}")
        init = {**self._init, **{k: v for k, v in init_params.items() if k in self._init}}
        if scene is None:
            scene = self.simulator.scene_name if self.simulator is not None else "FloorPlan1"
        seed = self._seed if seed is None else seed
        sim = self._make_sim(init)  # validates the parameters
        sim.reset(scene, seed)  # validates the scene name and the seed
        self._init, self._seed, self.simulator, self._meta = init, seed, sim, None
        self.last_event = self._event("Initialize", True, "", {"cameraFarPlane": 20.0, "cameraNearPlane": 0.1})
        return self.last_event

    def step(self, action: str | dict | None = None, **kwargs) -> Event:
        """Run an action: ``step(action="MoveAhead")``, ``step("RotateLeft", degrees=30)`` or ``step(dict(action=...))``.

        Raises:
            ValueError: the action failed with an errorCode of :data:`RAISING_ERROR_CODES` (not when
                ``lenient``), or no action was given.
            RuntimeError: the action failed and ``raise_for_failure=True`` was passed.
        """
        raise_for_failure = bool(kwargs.pop("raise_for_failure", False))
        if isinstance(action, dict):
            kwargs = {**action, **kwargs}
            action = kwargs.pop("action", None)
        if action is None:
            action = kwargs.pop("action", None)
        if action is None:
            raise ValueError("step() needs an action, e.g. step(action='MoveAhead')")
        if action == "Initialize":
            return self.reset(**{k: v for k, v in kwargs.items() if k in self._init})
        kwargs.pop("forceAction", None)
        kwargs.pop("renderImage", None)
        r = self.simulator.step(action, **kwargs)
        self.last_event = self._event(action, r.success, r.error_message, r.action_return, r.error_code)
        if not r.success:  # ai2thor.controller.Controller.step's rules
            if r.error_code in RAISING_ERROR_CODES and not self.lenient:
                raise ValueError(r.error_message)
            if raise_for_failure:
                raise RuntimeError(r.error_message or f"{action} failed")
        return self.last_event

    def stop(self) -> None:
        self.simulator = None

    @property
    def scene_name(self) -> str:
        return self.simulator.scene_name

    # -- metadata ---------------------------------------------------------------------------
    def _scene_meta(self) -> _SceneMeta:
        """The metadata parts that change only with the scene (cached per scene version)."""
        truth = self.simulator.static_truth()  # the same list until the scene changes
        if self._meta is None or self._meta.truth is not truth:
            self._meta = _SceneMeta(truth, self._meta)
        return self._meta

    _meta: _SceneMeta | None = None

    def _event(self, action: str, success: bool, error: str, action_return, error_code: str | None = None) -> Event:
        """The event of the current state; its metadata is built on first access, from this moment's state."""
        sim = self.simulator
        f = sim.frame()
        sm = self._scene_meta()
        build = functools.partial(
            _metadata, sm=sm, frame=f, agent_pos=sim.agent_position(), agent_yaw=float(sim.agent_yaw),
            horizon=float(sim.horizon), visibility_distance=float(sim.config.visibility_distance),
            scene_name=sim.scene_name, init=dict(self._init), action=action, success=success, error=error,
            error_code=error_code, action_return=action_return, current_time=float(time.perf_counter() - self._t0))
        return Event(build, f, bool(self._init["renderDepthImage"]), bool(self._init["renderInstanceSegmentation"]),
                     colors=sm.color_maps)

    @staticmethod
    def _object_meta(o: SimObject) -> dict:
        """An object's metadata dict; ``distance`` and the visibility flags are filled in per event."""
        sp = cat.CATALOGUE.get(o.object_type)
        small = o.object_type in cat.SMALL
        h = hashlib.md5(o.object_id.encode()).hexdigest()[:8]
        obb = None
        if small:
            # oriented box: the local box corners rotated by the yaw (Unity coordinates)
            lo, hi = o.aabb.min, o.aabb.max
            obb = {"cornerPoints": _box_dict(lo, hi)["cornerPoints"]}
        parents = list(o.parent_receptacles) if small else None
        return {
            "assetId": f"{o.object_type}_{int(h[:2], 16) % 30 + 1}" if small else "",
            "axisAlignedBoundingBox": _box_dict(o.aabb.min, o.aabb.max),
            "breakable": o.object_type in ("Mug", "Cup", "Bowl", "Plate", "Vase", "CellPhone", "Laptop", "Bottle"),
            "canBeUsedUp": o.object_type in ("ToiletPaper", "SoapBar"),
            "canFillWithLiquid": o.object_type in ("Mug", "Cup", "Bowl", "Pot", "Kettle", "Bottle"),
            "controlledObjects": None,
            "cookable": o.object_type in ("Bread", "Tomato"),
            "dirtyable": o.object_type in ("Mug", "Cup", "Bowl", "Plate", "Pot", "Pan"),
            "distance": 0.0,
            "fillLiquid": None,
            "isBroken": False,
            "isColdSource": o.object_type == "Fridge",
            "isCooked": False,
            "isDirty": False,
            "isFilledWithLiquid": False,
            "isHeatSource": o.object_type == "StoveBurner",
            "isInteractable": False,
            "isMoving": False,
            "isOpen": False,
            "isPickedUp": False,
            "isSliced": False,
            "isToggled": False,
            "isUsedUp": False,
            "mass": float(sp.mass) if sp else 1.0,
            "moveable": bool(o.moveable),
            "name": f"{o.object_type}_{h}",
            "objectId": o.object_id,
            "objectOrientedBoundingBox": obb,
            "objectType": o.object_type,
            "openable": o.object_type in ("Fridge",),
            "openness": 0.0,
            "parentReceptacles": parents,
            "pickupable": bool(o.pickupable),
            "position": _unity(o.position),
            "receptacle": bool(o.receptacle),
            "receptacleObjectIds": list(o.receptacle_object_ids),
            "rotation": {"x": 0.0, "y": float((90.0 - o.yaw_deg) % 360.0), "z": 0.0},
            "salientMaterials": list(sp.materials) if (sp and small) else (["Wood"] if o.object_type == "Floor" else None),
            "sliceable": o.object_type in ("Apple", "Bread", "Tomato"),
            "temperature": "RoomTemp",
            "toggleable": o.object_type in ("StoveBurner", "Laptop", "Television", "FloorLamp"),
            "visible": False,
        }


def _metadata(sm: _SceneMeta, frame: Frame, agent_pos: np.ndarray, agent_yaw: float, horizon: float,
              visibility_distance: float, scene_name: str, init: dict, action, success: bool, error: str,
              error_code: str | None, action_return, current_time: float) -> dict:
    """AI2-THOR metadata of one event: the scene version's cached object dicts (fresh copies) with
    the distances and visibility of this frame."""
    cam = frame.T_wc[:3, 3]
    visible_ids = instances_in(frame)
    metas = []
    for so, half, static in sm.entries:
        d = so.position - cam
        dist = math.sqrt(d.dot(d))  # = np.linalg.norm, bit for bit
        vis = so.instance_id in visible_ids and (so.structural or dist <= visibility_distance + half)
        m = _fresh_object(static)
        m["distance"], m["isInteractable"], m["visible"] = dist, vis, vis
        metas.append(m)
    sim_yaw_unity = (90.0 - agent_yaw) % 360.0
    md = {
        "actionFloatReturn": 0.0,
        "actionFloatsReturn": None,
        "actionIntReturn": 0,
        "actionReturn": action_return,
        "actionStringsReturn": None,
        "actionVector3sReturn": None,
        "agent": {"cameraHorizon": horizon, "inHighFrictionArea": False, "isStanding": True,
                  "name": "agent", "position": _unity(agent_pos),
                  "rotation": {"x": 0.0, "y": float(sim_yaw_unity), "z": 0.0}},
        "agentId": 0,
        "arm": None,
        "cameraOrthSize": 0.0,
        "cameraPosition": _unity(cam),
        "collided": (not success) and error.startswith("Collided"),
        "collidedObjects": [error.split(": ", 1)[1]] if (not success and error.startswith("Collided")) else [],
        "colors": [{"color": list(c["color"]), "name": c["name"]} for c in sm.colors],
        "currentTime": current_time,
        "distances": [],
        "errorCode": None if success else error_code,
        "errorMessage": error,
        "flatSurfacesOnGrid": [],
        "fov": float(init["fieldOfView"]),
        "heldObjectPose": {"localPosition": {"x": 0.0, "y": -0.16, "z": 0.38},
                           "localRotation": {"x": 0.0, "y": 0.0, "z": 0.0},
                           "position": _unity(cam + np.array([0.38 * np.cos(np.deg2rad(agent_yaw)),
                                                              0.38 * np.sin(np.deg2rad(agent_yaw)), -0.16])),
                           "rotation": {"x": 0.0, "y": float(sim_yaw_unity), "z": 0.0}},
        "inventoryObjects": [],
        "isOpenableGrid": [],
        "isSceneAtRest": True,
        "lastAction": str(action),
        "lastActionSuccess": bool(success),
        "normals": [],
        "objectIdsInBox": [],
        "objects": metas,
        "sceneBounds": {"center": sm.scene_bounds["center"].copy(),
                        "cornerPoints": [c[:] for c in sm.scene_bounds["cornerPoints"]],
                        "size": sm.scene_bounds["size"].copy()},
        "sceneName": scene_name,
        "screenHeight": int(init["height"]),
        "screenWidth": int(init["width"]),
        "segmentedObjectIds": [],
        "thirdPartyCameras": [],
        "visibleRange": None,
    }
    return md


def _fresh_object(static: dict) -> dict:
    """A copy of a cached object dict that shares nothing mutable with it (events stay independent)."""
    m = static.copy()
    b = static["axisAlignedBoundingBox"]
    m["axisAlignedBoundingBox"] = {"center": b["center"].copy(), "cornerPoints": [c[:] for c in b["cornerPoints"]],
                                   "size": b["size"].copy()}
    b = static["objectOrientedBoundingBox"]
    if b is not None:
        m["objectOrientedBoundingBox"] = {"cornerPoints": [c[:] for c in b["cornerPoints"]]}
    m["position"] = static["position"].copy()
    m["rotation"] = static["rotation"].copy()
    m["receptacleObjectIds"] = static["receptacleObjectIds"][:]
    if static["parentReceptacles"] is not None:
        m["parentReceptacles"] = static["parentReceptacles"][:]
    if static["salientMaterials"] is not None:
        m["salientMaterials"] = static["salientMaterials"][:]
    return m


class _SceneMeta:
    """The metadata of one scene version: object dicts (without distance and visibility), colours, bounds.

    An object dict is reused from ``previous`` while the simulator keeps the object's truth entry
    (its pose, support and contents unchanged), so its boxes are computed once per pose.
    """

    def __init__(self, truth: list[tuple[SimObject, float]], previous: _SceneMeta | None):
        self.truth = truth
        old = previous.by_entry if previous is not None else {}
        self.by_entry: dict[int, tuple] = {}
        self.entries = []
        for so, half in truth:
            if so.structural and so.object_type != "Floor":
                continue
            hit = old.get(id(so))
            static = hit[1] if hit is not None and hit[0] is so else Controller._object_meta(so)
            self.by_entry[id(so)] = (so, static)
            self.entries.append((so, half, static))
        colors = [{"color": list(object_color(so.object_id)), "name": so.object_id} for so, _ in truth]
        colors += [{"color": list(object_color(t)), "name": t} for t in sorted({so.object_type for so, _ in truth})]
        self.colors = colors
        self.color_maps = _color_maps(colors)
        # = sim.scene_aabb() (the box of every enabled object), from the boxes the truth already holds
        lo = np.min([so.aabb.min for so, _ in truth], axis=0)
        hi = np.max([so.aabb.max for so, _ in truth], axis=0)
        self.scene_bounds = _box_dict(lo, hi)
