"""AI2-THOR-compatible facade over the built-in simulator.

``Controller(scene="FloorPlan1", width=300, height=300, fieldOfView=90, renderDepthImage=True,
renderInstanceSegmentation=True, gridSize=0.25, rotateStepDegrees=90)`` behaves like
``ai2thor.controller.Controller`` for navigation and relocation: ``step(action="MoveAhead")``
and ``reset(scene=...)`` return an :class:`Event` whose ``metadata`` follows AI2-THOR's schema in
AI2-THOR's own Unity coordinates (left-handed, y up), so code written for AI2-THOR runs on it.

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

import hashlib
import time

import numpy as np

from dsg_env.geometry import Frame, world_to_unity
from dsg_env.sim.base import SimObject
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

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
    """

    def __init__(self, metadata: dict, sim_frame: Frame, depth: bool, instances: bool):
        self.metadata = metadata
        self.sim_frame = sim_frame
        self.frame = sim_frame.rgb
        self.depth_frame = sim_frame.depth if depth else None
        self.object_id_to_color: dict[str, tuple[int, int, int]] = {}
        self.color_to_object_id: dict[tuple[int, int, int], str] = {}
        self.instance_segmentation_frame = None
        self.instance_masks: dict[str, np.ndarray] = {}
        self.instance_detections2D: dict[str, tuple[int, int, int, int]] = {}
        for c in metadata["colors"]:
            self.object_id_to_color[c["name"]] = tuple(c["color"])
            self.color_to_object_id[tuple(c["color"])] = c["name"]
        if instances and sim_frame.instance is not None:
            inst = sim_frame.instance
            ids = np.unique(inst)
            lut = np.zeros((int(ids.max()) + 1, 3), np.uint8)
            for i in ids:
                if i == 0:
                    continue
                oid = sim_frame.instance_ids.get(int(i))
                if oid is None:
                    continue
                col = self.object_id_to_color.get(oid, object_color(oid))
                lut[i] = col
                mask = inst == i
                self.instance_masks[oid] = mask
                rows = np.nonzero(mask.any(axis=1))[0]
                cols = np.nonzero(mask.any(axis=0))[0]
                self.instance_detections2D[oid] = (int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1]))
            self.instance_segmentation_frame = lut[inst]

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
        self._init, self._seed, self.simulator = init, seed, sim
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
    def _event(self, action: str, success: bool, error: str, action_return, error_code: str | None = None) -> Event:
        sim = self.simulator
        f = sim.frame()
        objs = sim.objects()
        cam = sim.camera_pose()[:3, 3]
        metas = [self._object_meta(o, cam) for o in objs if not o.structural or o.object_type == "Floor"]
        colors = []
        for o in objs:
            colors.append({"color": list(object_color(o.object_id)), "name": o.object_id})
        for t in sorted({o.object_type for o in objs}):
            colors.append({"color": list(object_color(t)), "name": t})
        agent_pos = sim.agent_position()
        bb = sim.scene_aabb()
        sb = _box_dict(bb.min, bb.max)
        sim_yaw_unity = (90.0 - sim.agent_yaw) % 360.0
        md = {
            "actionFloatReturn": 0.0,
            "actionFloatsReturn": None,
            "actionIntReturn": 0,
            "actionReturn": action_return,
            "actionStringsReturn": None,
            "actionVector3sReturn": None,
            "agent": {"cameraHorizon": float(sim.horizon), "inHighFrictionArea": False, "isStanding": True,
                      "name": "agent", "position": _unity(agent_pos),
                      "rotation": {"x": 0.0, "y": float(sim_yaw_unity), "z": 0.0}},
            "agentId": 0,
            "arm": None,
            "cameraOrthSize": 0.0,
            "cameraPosition": _unity(cam),
            "collided": (not success) and error.startswith("Collided"),
            "collidedObjects": [error.split(": ", 1)[1]] if (not success and error.startswith("Collided")) else [],
            "colors": colors,
            "currentTime": float(time.perf_counter() - self._t0),
            "distances": [],
            "errorCode": None if success else error_code,
            "errorMessage": error,
            "flatSurfacesOnGrid": [],
            "fov": float(self._init["fieldOfView"]),
            "heldObjectPose": {"localPosition": {"x": 0.0, "y": -0.16, "z": 0.38},
                               "localRotation": {"x": 0.0, "y": 0.0, "z": 0.0},
                               "position": _unity(cam + np.array([0.38 * np.cos(np.deg2rad(sim.agent_yaw)),
                                                                  0.38 * np.sin(np.deg2rad(sim.agent_yaw)), -0.16])),
                               "rotation": {"x": 0.0, "y": float(sim_yaw_unity), "z": 0.0}},
            "inventoryObjects": [],
            "isOpenableGrid": [],
            "isSceneAtRest": True,
            "lastAction": str(action),
            "lastActionSuccess": bool(success),
            "normals": [],
            "objectIdsInBox": [],
            "objects": metas,
            "sceneBounds": sb,
            "sceneName": sim.scene_name,
            "screenHeight": int(self._init["height"]),
            "screenWidth": int(self._init["width"]),
            "segmentedObjectIds": [],
            "thirdPartyCameras": [],
            "visibleRange": None,
        }
        return Event(md, f, bool(self._init["renderDepthImage"]), bool(self._init["renderInstanceSegmentation"]))

    @staticmethod
    def _object_meta(o: SimObject, cam) -> dict:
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
            "distance": float(np.linalg.norm(o.position - cam)),
            "fillLiquid": None,
            "isBroken": False,
            "isColdSource": o.object_type == "Fridge",
            "isCooked": False,
            "isDirty": False,
            "isFilledWithLiquid": False,
            "isHeatSource": o.object_type == "StoveBurner",
            "isInteractable": bool(o.visible),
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
            "visible": bool(o.visible),
        }
