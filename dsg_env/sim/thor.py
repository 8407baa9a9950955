"""The real AI2-THOR backend: :class:`~dsg_env.sim.base.EmbodiedSimulator` over
``ai2thor.controller.Controller``, converting its events to the project's ``Frame`` and z-up world.

Conversions (``dsg_env.geometry``): Unity ``(x, y, z)`` -> world ``(x, z, y)``; an AI2-THOR
heading ``rotation.y`` (clockwise from Unity +z seen from above) -> world yaw ``90 - y``
(counter-clockwise from world +x); ``cameraHorizon`` (positive looks down) -> the pitch of
``yaw_pitch_pose``. The instance image comes from ``instance_segmentation_frame`` through the
event's ``color_to_object_id``; structural surfaces keep their own ids like every object.

Which Controller actions each member uses: ``teleport`` -> ``Teleport`` (position, rotation,
horizon, standing); ``render_pose`` -> one third-party camera (``AddThirdPartyCamera``, then
``UpdateThirdPartyCamera``; its ``third_party_*_frames``), so the agent does not move;
``reachable_positions`` -> ``GetReachablePositions`` (cached until an object changes);
``relocate`` -> ``GetSpawnCoordinatesAboveReceptacle`` and ``PlaceObjectAtPoint`` per object;
``set_object_poses`` -> ``SetObjectPoses`` listing every movable object (AI2-THOR removes the
movable objects a call leaves out); ``reset(scene, seed)`` -> ``reset`` then ``InitialRandomSpawn``.

The Unity build is downloaded by ``ai2thor`` on first use; where it cannot be reached, or the
package is missing, :class:`ThorSimulator` raises :class:`ThorUnavailableError` (an ``OSError``) or
``ImportError`` with one clear line (the ``dsg`` CLI prints it and exits 2).
"""

from __future__ import annotations

import os
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsg_env.geometry import (
    AABB,
    Frame,
    intrinsics_from_fov,
    unity_to_world,
    world_to_unity,
    yaw_pitch_of,
    yaw_pitch_pose,
)
from dsg_env.sim.base import (
    STRUCTURAL_TYPES,
    EmbodiedSimulator,
    Relocation,
    RelocationConfig,
    RoomInfo,
    SimConfig,
    SimObject,
    StepResult,
)

__all__ = ["DOWNLOAD_HOST", "event_objects", "event_pose", "event_to_frame", "INSTALL_HINT", "instance_image",
           "thor_controller", "ThorConfig", "ThorSimulator", "ThorUnavailableError"]

DOWNLOAD_HOST = "s3-us-west-2.amazonaws.com"
INSTALL_HINT = "pip install 'dsg-env[thor]'"
_STRUCTURAL_PREFIXES = ("Floor", "Wall", "Ceiling", "StandardWall", "StandardCeiling", "StandardDoor", "Door")
# actions after whose success the objects may have changed (scene_version bumps, caches drop)
_OBJECT_ACTIONS = frozenset({"SetObjectPoses", "PlaceObjectAtPoint", "InitialRandomSpawn", "DisableObject",
                             "RemoveFromScene", "CreateObject", "CreateObjectAtLocation", "PutObject",
                             "PickupObject", "DropHandObject", "ThrowObject", "PushObject", "PullObject"})


class ThorUnavailableError(OSError):
    """The AI2-THOR Unity build cannot be started here (no local build, no download host, a failed start)."""


@dataclass
class ThorConfig(SimConfig):
    """Settings of :class:`ThorSimulator`: the :class:`~dsg_env.sim.base.SimConfig` fields (passed to
    the Controller as ``width``, ``height``, ``fieldOfView``, ``gridSize``, ``rotateStepDegrees``,
    ``visibilityDistance``; ``horizon_step`` is LookUp/LookDown's ``degrees``; ``agent_height`` and
    ``camera_height`` place the cameras of :meth:`ThorSimulator.render_pose`-based tours and are
    AI2-THOR's default agent) and:

    Attributes:
        controller_kwargs: further ``Controller`` parameters (``platform``, ``quality``,
            ``local_executable_path`` ...).
    """

    controller_kwargs: dict = field(default_factory=dict)

    def controller_params(self) -> dict:
        """The ``Controller`` parameters; ``snapToGrid`` is off for turns that are no multiple of 90
        degrees (Unity refuses ``snapToGrid=True`` with them at Initialize)."""
        return {"width": int(self.width), "height": int(self.height), "fieldOfView": float(self.fov),
                "gridSize": float(self.grid_size), "rotateStepDegrees": float(self.rotate_step),
                "visibilityDistance": float(self.visibility_distance), "snapToGrid": self.rotate_step % 90 == 0,
                "renderDepthImage": True, "renderInstanceSegmentation": True, **self.controller_kwargs}


def _is_structural(name: str) -> bool:
    return name.split("|")[0].startswith(_STRUCTURAL_PREFIXES)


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


def instance_image(seg, color_to_object_id: dict, id_of: dict[str, int]) -> tuple[np.ndarray | None, dict[int, str]]:
    """Instance ids from an instance segmentation image (None when it was not rendered).

    Colours of objects not in ``id_of`` (walls, doors, ceiling ...) get fresh ids appended; colours
    with no object name stay 0.

    Returns:
        ``([H, W] int32 | None, {instance id: object id})``.
    """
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
        name = color_to_object_id.get(col)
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


def _frame(md: dict, rgb, depth, seg, color_to_object_id: dict, T_wc: np.ndarray, index: int) -> Frame:
    H, W = int(md["screenHeight"]), int(md["screenWidth"])
    rgb = rgb if rgb is not None else np.zeros((H, W, 3), np.uint8)
    depth = depth if depth is not None else np.zeros((H, W), np.float32)
    depth = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    id_of = {o["objectId"]: k + 1 for k, o in enumerate(md.get("objects") or [])}
    inst, ids = instance_image(seg, color_to_object_id, id_of)
    return Frame(rgb=np.ascontiguousarray(np.asarray(rgb)[..., :3], dtype=np.uint8), depth=depth,
                 K=intrinsics_from_fov(W, H, float(md["fov"])), T_wc=T_wc, index=index, instance=inst,
                 instance_ids=ids, meta={"scene": md.get("sceneName", ""), "lastAction": md.get("lastAction", "")})


def event_to_frame(event, index: int = 0) -> Frame:
    """Convert an ``ai2thor.server.Event`` (its agent camera) to a :class:`~dsg_env.geometry.Frame`.

    Missing images (an event built from metadata only) become zeros of the screen size.
    """
    return _frame(event.metadata, event.frame, event.depth_frame, getattr(event, "instance_segmentation_frame", None),
                  event.color_to_object_id, event_pose(event.metadata), index)


def _preflight(params: dict) -> None:
    """Fail fast, in one line, when no Unity build is reachable (instead of a long download hang)."""
    exe = params.get("local_executable_path")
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
            "unreachable; use the built-in simulator (simulator='builtin') offline") from None


def thor_controller(**params):
    """``ai2thor.controller.Controller(**params)`` after the offline preflight.

    Raises:
        ImportError: one line, when ``ai2thor`` is not installed.
        ThorUnavailableError: one line, when no build is reachable.
    """
    try:
        from ai2thor.controller import Controller
    except ImportError as e:
        raise ImportError(f"AI2-THOR backend unavailable: the 'ai2thor' package is not installed ({INSTALL_HINT})") \
            from e
    _preflight(params)
    return Controller(**params)


class ThorSimulator(EmbodiedSimulator):
    """:class:`~dsg_env.sim.base.EmbodiedSimulator` over the real AI2-THOR (needs its Unity build and
    a display or ``platform=CloudRendering`` in ``controller_kwargs``).

    Args:
        config: :class:`ThorConfig`.
        controller_factory: ``factory(scene=..., **params)`` returning a started controller;
            default :func:`thor_controller`.

    Raises:
        ImportError, ThorUnavailableError: on the first ``reset``, one line, when ai2thor is not
            installed or its build cannot start.
    """

    def __init__(self, config: ThorConfig | None = None, controller_factory=None):
        self.config = (config or ThorConfig()).validate()
        intrinsics_from_fov(self.config.width, self.config.height, self.config.fov)  # validates with a clear message
        self._factory = controller_factory or thor_controller
        self._controller = None
        self._event = None
        self._index = 0
        self._frame_of = (None, None)  # (event, Frame) of the last frame() conversion
        self._objects_of = (None, None)  # (event, objects)
        self._reachable = None
        self._third_party = False
        self.scene_name = ""
        self.seed: int | None = None
        self.scene_version = -1

    @property
    def controller(self):
        """The AI2-THOR controller (None before the first ``reset``)."""
        return self._controller

    # -- lifecycle --------------------------------------------------------------------------
    def _start(self, scene: str):
        try:
            return self._factory(scene=scene, **self.config.controller_params())
        except (ImportError, ThorUnavailableError):
            raise
        except Exception as e:  # the build download/start fails in many ways; say it in one line
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ThorUnavailableError(f"AI2-THOR backend unavailable: cannot start the Unity build ({msg}); "
                                       "use the built-in simulator (simulator='builtin') offline") from None

    def reset(self, scene: str, seed: int | None = None) -> Frame:
        if self._controller is None:
            self._controller = self._start(scene)
            self._event = self._controller.last_event
        else:
            self._event = self._controller.reset(scene=scene)
        self._third_party = False  # a reset drops the third-party cameras
        if seed is not None:
            self._event = self._controller.step(action="InitialRandomSpawn", randomSeed=int(seed))
        self.scene_name, self.seed = str(scene), None if seed is None else int(seed)
        self._changed()
        self._index = 0
        return self.frame()

    def close(self) -> None:
        if self._controller is not None:
            try:
                self._controller.stop()
            finally:
                self._controller = None

    def _changed(self) -> None:
        self.scene_version += 1
        self._reachable = None

    def _require(self):
        if self._controller is None or self._event is None:
            raise RuntimeError("no scene loaded: call reset(scene) first")
        return self._controller

    def _md(self) -> dict:
        """The metadata of the agent's last event."""
        self._require()
        return self._event.metadata

    # -- actions ----------------------------------------------------------------------------
    def _call(self, action: str, **kwargs):
        """One Controller step; the ValueError ai2thor raises for invalid actions/arguments becomes
        a failed event (the controller's ``last_event``)."""
        c = self._require()
        try:
            return c.step(action=action, **kwargs)
        except ValueError:
            return c.last_event

    def step(self, action: str, **kwargs) -> StepResult:
        if action in ("LookUp", "LookDown"):
            kwargs.setdefault("degrees", float(self.config.horizon_step))
        self._event = self._call(action, **kwargs)
        self._index += 1
        md = self._event.metadata
        ok = bool(md["lastActionSuccess"])
        if ok and action in _OBJECT_ACTIONS:
            self._changed()
        return StepResult(ok, str(md["errorMessage"] or ""), self.frame(), md.get("actionReturn"),
                          md.get("errorCode") or None)

    def teleport(self, xy, yaw_deg: float | None = None, horizon: float | None = None) -> StepResult:
        ag = self._md()["agent"]
        xy = np.asarray(xy, dtype=np.float64)
        rot = dict(ag["rotation"]) if yaw_deg is None else {"x": 0.0, "y": float((90.0 - yaw_deg) % 360.0), "z": 0.0}
        return self.step("Teleport", position={"x": float(xy[0]), "y": float(ag["position"]["y"]), "z": float(xy[1])},
                         rotation=rot, horizon=float(ag["cameraHorizon"] if horizon is None else horizon),
                         standing=True)

    # -- agent and camera -------------------------------------------------------------------
    @property
    def agent_xy(self) -> np.ndarray:
        return unity_to_world(self._event.metadata["agent"]["position"])[:2]

    @property
    def agent_yaw(self) -> float:
        return float((90.0 - self._event.metadata["agent"]["rotation"]["y"]) % 360.0)

    @property
    def horizon(self) -> float:
        return float(self._event.metadata["agent"]["cameraHorizon"])

    def camera_pose(self) -> np.ndarray:
        return event_pose(self._event.metadata)

    def frame(self) -> Frame:
        if self._event is None:
            raise RuntimeError("no frame yet: call reset(scene) first")
        if self._frame_of[0] is not self._event:
            self._frame_of = (self._event, event_to_frame(self._event, self._index))
        return self._frame_of[1]

    def render_pose(self, T_wc: np.ndarray, want_rgb: bool = True) -> Frame:
        """The view of one third-party camera at ``T_wc`` (the agent and its frame stay)."""
        pos, yaw, pitch = yaw_pitch_of(T_wc)
        u = world_to_unity(pos)
        cam = dict(position={"x": float(u[0]), "y": float(u[1]), "z": float(u[2])},
                   rotation={"x": float(pitch), "y": float((90.0 - yaw) % 360.0), "z": 0.0},
                   fieldOfView=float(self.config.fov))
        if self._third_party:
            ev = self._call("UpdateThirdPartyCamera", thirdPartyCameraId=0, **cam)
        else:
            ev = self._call("AddThirdPartyCamera", **cam)
        md = ev.metadata
        if not md["lastActionSuccess"]:
            raise RuntimeError(f"render_pose: {md['lastAction']} failed: {md['errorMessage']}")
        self._third_party = True

        def first(frames):
            return frames[0] if frames else None

        rgb = first(ev.third_party_camera_frames) if want_rgb else None
        return _frame(md, rgb, first(ev.third_party_depth_frames), first(ev.third_party_instance_segmentation_frames),
                      ev.color_to_object_id, yaw_pitch_pose(pos, yaw, pitch), 0)

    # -- ground truth -------------------------------------------------------------------------
    def objects(self) -> list[SimObject]:
        if self._objects_of[0] is not self._event:
            self._objects_of = (self._event, event_objects(self._md()))
        return list(self._objects_of[1])

    def reachable_positions(self) -> np.ndarray:
        """``GetReachablePositions`` in the world frame, snapped to the ``grid_size`` lattice (AI2-THOR's
        float32 positions are off it by ~1e-7); cached until an object changes."""
        if self._reachable is None:
            ev = self._call("GetReachablePositions")
            if not ev.metadata["lastActionSuccess"]:
                raise RuntimeError(f"GetReachablePositions failed: {ev.metadata['errorMessage']}")
            pts = np.array([unity_to_world(p) for p in ev.metadata["actionReturn"] or []],
                           dtype=np.float64).reshape(-1, 3)
            g = float(self.config.grid_size)
            snapped = np.round(pts[:, :2] / g) * g
            near = np.abs(snapped - pts[:, :2]) < 1e-3
            pts[:, :2] = np.where(near, snapped, pts[:, :2])
            self._reachable = pts
        return self._reachable.copy()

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
        md = self._md()
        cw = unity_to_world(np.asarray(md["sceneBounds"]["cornerPoints"], dtype=np.float64))
        bounds = AABB(cw.min(axis=0), cw.max(axis=0))
        res = float(self.config.grid_size)
        shape = np.maximum(1, np.ceil((bounds.max[:2] - bounds.min[:2]) / res).astype(int))[::-1]
        occ = np.ones(shape, bool)
        reach = self.reachable_positions()
        if len(reach):
            ij = np.floor((reach[:, :2] - bounds.min[:2]) / res).astype(int)
            ij = np.clip(ij, 0, np.array(shape[::-1]) - 1)
            occ[ij[:, 1], ij[:, 0]] = False
        recs = [o.object_id for o in self.objects() if o.receptacle and not o.structural]
        return RoomInfo(_kind_of(self.scene_name or md.get("sceneName", "")), bounds, recs, occ,
                        bounds.min[:2].copy(), res)

    # -- object changes -----------------------------------------------------------------------
    def set_object_poses(self, poses: list[dict]) -> StepResult:
        """``SetObjectPoses`` with every movable object listed (the given poses replace theirs)."""
        md = self._md()
        by_id = {o["objectId"]: o for o in md["objects"]}
        listed = {}
        for p in poses:
            oid = p.get("objectId", p.get("objectName"))
            o = by_id.get(oid) or next((x for x in md["objects"] if x["name"] == oid), None)
            if o is None:
                return self.step("SetObjectPoses", objectPoses=[{"objectName": str(oid), "position": p["position"]}])
            pos = p["position"]
            if not isinstance(pos, dict):
                u = world_to_unity(np.asarray(pos, dtype=np.float64))
                pos = {"x": float(u[0]), "y": float(u[1]), "z": float(u[2])}
            if "rotation" in p:
                rot = p["rotation"]
            elif "yaw_deg" in p:
                rot = {"x": 0.0, "y": float((90.0 - p["yaw_deg"]) % 360.0), "z": 0.0}
            else:
                rot = o["rotation"]
            listed[o["objectId"]] = {"objectName": o["name"], "position": pos, "rotation": rot}
        keep = [{"objectName": o["name"], "position": o["position"], "rotation": o["rotation"]}
                for o in md["objects"] if (o["pickupable"] or o["moveable"]) and o["objectId"] not in listed]
        return self.step("SetObjectPoses", objectPoses=keep + list(listed.values()))

    def relocate(self, n: int | None = None, seed: int = 0) -> list[Relocation]:
        """Move up to ``n`` pickupable objects, each to a point above another receptacle
        (``GetSpawnCoordinatesAboveReceptacle``) within ``reach_distance`` of a reachable position,
        by ``PlaceObjectAtPoint``; the draws as :class:`~dsg_env.sim.base.RelocationConfig` says."""
        cfg = RelocationConfig()
        rng = np.random.default_rng(int(seed))
        objs = sorted((o for o in self.objects() if o.pickupable and not o.structural), key=lambda o: o.object_id)
        recs = sorted((o for o in self.objects() if o.receptacle and not o.pickupable and not o.structural),
                      key=lambda o: o.object_id)
        k = int(rng.integers(cfg.min_objects, cfg.max_objects + 1)) if n is None else int(n)
        k = min(max(k, 0), len(objs))
        reach = self.reachable_positions()[:, :2]
        out = []
        for j in rng.permutation(len(objs))[:k]:
            o = objs[int(j)]
            for _ in range(cfg.tries_per_object):
                rec = recs[int(rng.integers(len(recs)))] if recs else None
                if rec is None or rec.object_id in o.parent_receptacles:
                    continue
                ev = self._call("GetSpawnCoordinatesAboveReceptacle", objectId=rec.object_id, anywhere=True)
                pts = [p for p in (ev.metadata["actionReturn"] or []) if ev.metadata["lastActionSuccess"]]
                if cfg.reach_distance is not None and len(reach):
                    pts = [p for p in pts if np.min(np.linalg.norm(reach - unity_to_world(p)[:2], axis=1))
                           <= cfg.reach_distance]
                if not pts:
                    continue
                p = pts[int(rng.integers(len(pts)))]
                r = self.step("PlaceObjectAtPoint", objectId=o.object_id, position=dict(p))
                if not r.success:
                    continue
                now = next(x for x in self.objects() if x.object_id == o.object_id)
                out.append(Relocation(o.object_id, o.object_type, (o.parent_receptacles or [None])[0],
                                      (now.parent_receptacles or [rec.object_id])[0], o.position.copy(),
                                      now.position.copy(), o.yaw_deg, now.yaw_deg, False))
                break
        return out


def _kind_of(scene_name: str) -> str:
    low = scene_name.lower()
    for k, w in (("kitchen", "kitchen"), ("living_room", "living"), ("bedroom", "bedroom"), ("bathroom", "bathroom")):
        if w in low:
            return k
    m = re.search(r"FloorPlan(\d+)", scene_name)
    if not m:
        return "unknown"
    from dsg_env.sim.scenes import floorplan_kind

    return floorplan_kind(int(m.group(1))) or "unknown"
