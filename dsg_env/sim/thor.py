"""The real AI2-THOR backend: the :class:`~dsg_env.sim.base.Simulator` interface over
``ai2thor.controller.Controller``, converting its events to the project's ``Frame`` and z-up world.

Conversions (``dsg_env.geometry``): Unity ``(x, y, z)`` -> world ``(x, z, y)``; an AI2-THOR
heading ``rotation.y`` (clockwise from Unity +z seen from above) -> world yaw ``90 - y``
(counter-clockwise from world +x); ``cameraHorizon`` (positive looks down) -> the pitch of
``yaw_pitch_pose``. The instance image comes from ``instance_segmentation_frame`` through the
event's ``color_to_object_id``; structural surfaces keep their own ids like every object.

The Unity build is downloaded by ``ai2thor`` on first use; where it cannot be reached,
:class:`ThorSimulator` raises :class:`ThorUnavailableError` with one clear line.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np

from dsg_env.geometry import AABB, Frame, intrinsics_from_fov, unity_to_world, yaw_pitch_pose
from dsg_env.sim.base import STRUCTURAL_TYPES, RoomInfo, SimObject, Simulator, StepResult

DOWNLOAD_HOST = "s3-us-west-2.amazonaws.com"
_STRUCTURAL_PREFIXES = ("Floor", "Wall", "Ceiling", "StandardWall", "StandardCeiling", "StandardDoor", "Door")


class ThorUnavailableError(RuntimeError):
    """The AI2-THOR Unity build cannot be started here."""


def _is_structural(name: str) -> bool:
    return name.split("|")[0].startswith(_STRUCTURAL_PREFIXES)


def _structural_type(name: str) -> str:
    head = name.split("|")[0]
    if head.startswith("Floor"):
        return "Floor"
    if "Ceiling" in head:
        return "Ceiling"
    return "Wall"


def event_pose(metadata: dict) -> np.ndarray:
    """``T_wc`` (world z up, OpenCV camera) of an AI2-THOR event's camera."""
    cam = unity_to_world(metadata["cameraPosition"])
    agent = metadata["agent"]
    yaw = 90.0 - float(agent["rotation"]["y"])
    return yaw_pitch_pose(cam, yaw, float(agent["cameraHorizon"]))


def event_objects(metadata: dict) -> list[SimObject]:
    """Ground-truth objects of an AI2-THOR event in the world frame (ids as in the event)."""
    out = []
    for k, o in enumerate(metadata.get("objects") or []):
        corners = np.asarray(o["axisAlignedBoundingBox"]["cornerPoints"], dtype=np.float64)
        cw = unity_to_world(corners)
        out.append(SimObject(
            object_id=o["objectId"], object_type=o["objectType"], instance_id=k + 1,
            position=unity_to_world(o["position"]), yaw_deg=float((90.0 - o["rotation"]["y"]) % 360.0),
            aabb=AABB(cw.min(axis=0), cw.max(axis=0)), parent_receptacles=list(o.get("parentReceptacles") or []),
            receptacle_object_ids=list(o.get("receptacleObjectIds") or []), pickupable=bool(o["pickupable"]),
            moveable=bool(o["moveable"]), receptacle=bool(o["receptacle"]), visible=bool(o["visible"]),
            structural=o["objectType"] in STRUCTURAL_TYPES))
    return out


def instance_image(event, id_of: dict[str, int]) -> tuple[np.ndarray | None, dict[int, str]]:
    """Instance ids from ``event.instance_segmentation_frame`` (None when it was not rendered).

    Colours of objects not in ``id_of`` (walls, doors, ceiling ...) get fresh ids appended; colours
    with no object name stay 0.

    Returns:
        ``([H, W] int32 | None, {instance id: object id})``.
    """
    seg = getattr(event, "instance_segmentation_frame", None)
    ids = {v: k for k, v in id_of.items()}
    if seg is None:
        return None, ids
    seg = np.asarray(seg)[..., :3].astype(np.int64)
    key = (seg[..., 0] << 16) | (seg[..., 1] << 8) | seg[..., 2]
    uniq, inv = np.unique(key.reshape(-1), return_inverse=True)
    lut = np.zeros(len(uniq), np.int32)
    nxt = max(id_of.values(), default=0) + 1
    for j, kcode in enumerate(uniq):
        col = (int(kcode >> 16) & 255, int(kcode >> 8) & 255, int(kcode) & 255)
        name = event.color_to_object_id.get(col)
        if name is None:
            continue
        if name not in id_of:
            if "|" not in name and not _is_structural(name):
                continue  # a bare type name: not an object instance
            id_of[name] = nxt
            ids[nxt] = name
            nxt += 1
        lut[j] = id_of[name]
    return lut[inv].reshape(key.shape).astype(np.int32), ids


def event_to_frame(event, index: int = 0) -> Frame:
    """Convert an ``ai2thor.server.Event`` to a :class:`~dsg_env.geometry.Frame`.

    Missing images (an event built from metadata only) become zeros of the screen size.
    """
    md = event.metadata
    H, W = int(md["screenHeight"]), int(md["screenWidth"])
    rgb = event.frame if event.frame is not None else np.zeros((H, W, 3), np.uint8)
    depth = event.depth_frame if event.depth_frame is not None else np.zeros((H, W), np.float32)
    depth = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    id_of = {o["objectId"]: k + 1 for k, o in enumerate(md.get("objects") or [])}
    inst, ids = instance_image(event, id_of)
    return Frame(rgb=np.ascontiguousarray(rgb[..., :3], dtype=np.uint8), depth=depth,
                 K=intrinsics_from_fov(W, H, float(md["fov"])), T_wc=event_pose(md), index=index,
                 instance=inst, instance_ids=ids, meta={"scene": md.get("sceneName", ""),
                                                        "lastAction": md.get("lastAction", "")})


class ThorSimulator(Simulator):
    """Simulator over the real AI2-THOR (needs its Unity build and a display or CloudRendering).

    Args:
        width, height, fov, grid_size, rotate_step: as AI2-THOR's ``Controller`` parameters.
        controller_factory: callable returning a started controller (tests inject one); default
            ``ai2thor.controller.Controller``.
        **thor_kwargs: further ``Controller`` parameters (``platform``, ``quality`` ...).

    Raises:
        ThorUnavailableError: one line, when ai2thor is not installed or its build cannot start.
    """

    def __init__(self, width: int = 300, height: int = 300, fov: float = 90.0, grid_size: float = 0.25,
                 rotate_step: float = 90.0, controller_factory=None, **thor_kwargs):
        intrinsics_from_fov(width, height, fov)  # validates size and FOV with a clear message
        self._params = dict(width=int(width), height=int(height), fieldOfView=float(fov), gridSize=float(grid_size),
                            rotateStepDegrees=float(rotate_step), renderDepthImage=True,
                            renderInstanceSegmentation=True, **thor_kwargs)
        self._factory = controller_factory
        self._controller = None
        self._event = None
        self._index = 0

    def _preflight(self) -> None:
        """Fail fast, in one line, when no Unity build is reachable (instead of a long download hang)."""
        exe = self._params.get("local_executable_path")
        if exe:
            if not os.path.exists(exe):
                raise ThorUnavailableError(f"AI2-THOR backend unavailable: no Unity build at {exe}")
            return
        releases = Path(os.path.expanduser("~")) / ".ai2thor" / "releases"
        if releases.is_dir() and any(releases.iterdir()):
            return
        host, _, port = os.environ.get("DSG_THOR_DOWNLOAD_HOST", DOWNLOAD_HOST).partition(":")
        try:
            socket.create_connection((host, int(port or 80)), timeout=3.0).close()
        except OSError:
            raise ThorUnavailableError(
                f"AI2-THOR backend unavailable: no local build in {releases} and the download host {host} is "
                "unreachable; use the built-in simulator (dsg_env.sim.builtin) offline") from None

    def _start(self, scene: str):
        factory = self._factory
        if factory is None:
            try:
                from ai2thor.controller import Controller
            except ImportError as e:
                raise ThorUnavailableError("AI2-THOR backend unavailable: the 'ai2thor' package is not installed "
                                           "(pip install 'dsg-env[thor]')") from e
            self._preflight()
            factory = Controller
        try:
            return factory(scene=scene, **self._params)
        except Exception as e:  # the build download/start fails in many ways; say it in one line
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ThorUnavailableError(f"AI2-THOR backend unavailable: cannot start the Unity build ({msg}); "
                                       "use the built-in simulator (dsg_env.sim.builtin) offline") from None

    def reset(self, scene: str, seed: int | None = None) -> Frame:
        if self._controller is None:
            self._controller = self._start(scene)
            self._event = self._controller.last_event
        else:
            self._event = self._controller.reset(scene=scene)
        if seed is not None:
            self._event = self._controller.step(action="InitialRandomSpawn", randomSeed=int(seed))
        self._index = 0
        return self.frame()

    def step(self, action: str, **kwargs) -> StepResult:
        if self._controller is None:
            raise RuntimeError("no scene loaded: call reset(scene) first")
        self._event = self._controller.step(action=action, **kwargs)
        self._index += 1
        md = self._event.metadata
        return StepResult(bool(md["lastActionSuccess"]), str(md["errorMessage"] or ""), self.frame(),
                          md.get("actionReturn"), md.get("errorCode") or None)

    def frame(self) -> Frame:
        if self._event is None:
            raise RuntimeError("no frame yet: call reset(scene) first")
        return event_to_frame(self._event, self._index)

    def objects(self) -> list[SimObject]:
        return event_objects(self._event.metadata)

    def set_object_poses(self, poses: list[dict]) -> StepResult:
        thor_poses = []
        names = {o["objectId"]: o["name"] for o in self._event.metadata["objects"]}
        for p in poses:
            oid = p.get("objectId", p.get("objectName"))
            pos = p["position"]
            if not isinstance(pos, dict):
                w = np.asarray(pos, dtype=np.float64)
                pos = {"x": float(w[0]), "y": float(w[2]), "z": float(w[1])}
            rot = p.get("rotation", {"x": 0.0, "y": float((90.0 - p.get("yaw_deg", 0.0)) % 360.0), "z": 0.0})
            thor_poses.append({"objectName": names.get(oid, oid), "position": pos, "rotation": rot})
        return self.step("SetObjectPoses", objectPoses=thor_poses)

    def reachable_positions(self) -> np.ndarray:
        r = self.step("GetReachablePositions")
        pts = r.action_return or []
        return np.array([unity_to_world(p) for p in pts], dtype=np.float64).reshape(-1, 3)

    def object_points(self, object_id: str, n: int = 256, seed: int = 0) -> np.ndarray:
        """AI2-THOR exposes no meshes: points sampled on the faces of the object's box."""
        o = {s.object_id: s for s in self.objects()}.get(object_id)
        if o is None:
            raise KeyError(f"Object ID {object_id} appears to be invalid (not in this scene)")
        rng = np.random.default_rng(seed)
        p = rng.uniform(o.aabb.min, o.aabb.max, size=(int(n), 3))
        ax = rng.integers(3, size=int(n))
        side = rng.integers(2, size=int(n))
        p[np.arange(int(n)), ax] = np.where(side == 1, o.aabb.max[ax], o.aabb.min[ax])
        return p

    def room_info(self) -> RoomInfo:
        md = self._event.metadata
        cw = unity_to_world(np.asarray(md["sceneBounds"]["cornerPoints"], dtype=np.float64))
        bounds = AABB(cw.min(axis=0), cw.max(axis=0))
        res = 0.25
        shape = np.maximum(1, np.ceil((bounds.max[:2] - bounds.min[:2]) / res).astype(int))[::-1]
        occ = np.ones(shape, bool)
        reach = self.reachable_positions()
        if len(reach):
            ij = np.floor((reach[:, :2] - bounds.min[:2]) / res).astype(int)
            ij = np.clip(ij, 0, np.array(shape[::-1]) - 1)
            occ[ij[:, 1], ij[:, 0]] = False
        recs = [o.object_id for o in self.objects() if o.receptacle and not o.structural]
        name = md.get("sceneName", "")
        kind = _kind_of(name)
        return RoomInfo(kind, bounds, recs, occ, bounds.min[:2].copy(), res)

    def close(self) -> None:
        if self._controller is not None:
            try:
                self._controller.stop()
            finally:
                self._controller = None


def _kind_of(scene_name: str) -> str:
    import re

    low = scene_name.lower()
    for k, w in (("kitchen", "kitchen"), ("living_room", "living"), ("bedroom", "bedroom"), ("bathroom", "bathroom")):
        if w in low:
            return k
    m = re.search(r"FloorPlan(\d+)", scene_name)
    if not m:
        return "unknown"
    from dsg_env.sim.scenes import floorplan_kind

    return floorplan_kind(int(m.group(1))) or "unknown"
