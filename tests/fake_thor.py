"""A fake ``ai2thor.controller.Controller`` serving real ``ai2thor.server.Event`` objects built from
the recorded AI2-THOR metadata fixture (``fixtures/ai2thor/event_metadata_kitchen.json``).

Every event starts from a deep copy of the recorded metadata; the actions the AI2-THOR backend
uses change what they change in AI2-THOR (the agent's pose, an object's position and box, its
parent receptacle, ``actionReturn``, ``lastAction*``, ``errorCode``), and the images are painted
from the objects' boxes (each box's projected rectangle in its segmentation colour, nearest last)
and handed to the Event as Unity's raw bottom-up buffers, so ``Event.add_image*`` parses them as it
parses a real build's. Unknown actions and invalid arguments raise ``ValueError`` after setting
``last_event``, as ``Controller.step`` does. ``calls`` records every ``(action, kwargs)``.

Not modelled: physics, occlusion inside a box's rectangle, meshes, openable objects, the walls.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from ai2thor.server import DepthFormat, Event

from dsg_env.geometry import intrinsics_from_fov, unity_to_world, world_to_camera, yaw_pitch_pose

NEAR, FAR = 0.1, 20.0
AGENT_RADIUS = 0.2
CAMERA_OFFSET = 0.675  # cameraPosition.y - agent y in the fixture
_AXES = {"MoveAhead": 0.0, "MoveRight": 90.0, "MoveBack": 180.0, "MoveLeft": 270.0}  # added to rotation.y


def fixture_path(shared_dir: Path) -> Path:
    return Path(shared_dir) / "fixtures" / "ai2thor" / "event_metadata_kitchen.json"


class FakeController:
    """Stands in for ``ai2thor.controller.Controller(scene=..., **params)`` (see the module docstring).

    ``FakeController.metadata_path`` must be set to the fixture before use.
    """

    metadata_path: Path | None = None

    def __init__(self, scene: str = "FloorPlan1", width: int = 300, height: int = 300, fieldOfView: float = 90.0,
                 gridSize: float = 0.25, rotateStepDegrees: float = 90.0, visibilityDistance: float = 1.5,
                 snapToGrid: bool = True, renderDepthImage: bool = False, renderInstanceSegmentation: bool = False,
                 **other):
        if snapToGrid and rotateStepDegrees % 90 != 0:  # Unity refuses this combination at Initialize
            raise ValueError(f"Invalid values 'rotateStepDegrees': {rotateStepDegrees} and 'snapToGrid': True")
        self.params = dict(width=width, height=height, fieldOfView=fieldOfView, gridSize=gridSize,
                           rotateStepDegrees=rotateStepDegrees, visibilityDistance=visibilityDistance,
                           renderDepthImage=renderDepthImage, renderInstanceSegmentation=renderInstanceSegmentation,
                           snapToGrid=snapToGrid, **other)
        self.recorded = json.loads(Path(self.metadata_path).read_text())
        self.calls: list[tuple[str, dict]] = []
        self.stopped = False
        self.reset(scene)

    # -- controller API ---------------------------------------------------------------------
    def reset(self, scene: str | None = None, **_):
        md = copy.deepcopy(self.recorded)
        md.update(sceneName=str(scene or md["sceneName"]), screenWidth=int(self.params["width"]),
                  screenHeight=int(self.params["height"]), fov=float(self.params["fieldOfView"]),
                  thirdPartyCameras=[])
        named = {c["name"] for c in md["colors"]}
        for k, o in enumerate(md["objects"]):  # the trimmed fixture lacks some objects' colours
            if o["objectId"] not in named:
                md["colors"].append({"color": [(37 * k + 11) % 256, (91 * k + 7) % 256, 250], "name": o["objectId"]})
        self.md = md
        self.calls.append(("Initialize", {"scene": scene}))
        return self._emit("Initialize", True, "", None)

    def step(self, action=None, **kwargs):
        if isinstance(action, dict):
            kwargs = {**action, **kwargs}
            action = kwargs.pop("action")
        self.calls.append((action, copy.deepcopy(kwargs)))
        handler = getattr(self, f"_a_{action}", None)
        if handler is None:
            self._emit(action, False, f"Invalid action: {action}", None, "InvalidAction")
            raise ValueError(self.last_event.metadata["errorMessage"])
        try:
            ret = handler(**kwargs)
        except TypeError as e:
            self._emit(action, False, str(e), None, "InvalidArgument")
            raise ValueError(str(e)) from None
        except _Failed as e:
            return self._emit(action, False, str(e), None, e.code)
        return self._emit(action, True, "", ret)

    def stop(self):
        self.stopped = True

    # -- geometry ---------------------------------------------------------------------------
    def _obj(self, object_id):
        for o in self.md["objects"]:
            if o["objectId"] == object_id or o["name"] == object_id:
                return o
        raise _Failed(f"Object ID appears to be invalid: {object_id}")

    def _obstacles(self):
        out = []
        for o in self.md["objects"]:
            if o["pickupable"] or o["objectType"] == "Floor":
                continue
            c = np.asarray(o["axisAlignedBoundingBox"]["cornerPoints"], np.float64)
            if c[:, 1].min() < 1.8:
                out.append((c[:, 0].min(), c[:, 0].max(), c[:, 2].min(), c[:, 2].max()))
        return out

    def _free(self, x: float, z: float) -> bool:
        f = np.asarray(self._obj("Floor|+00.00|+00.00|+00.00")["axisAlignedBoundingBox"]["cornerPoints"])
        m = 0.25
        if not (f[:, 0].min() + m <= x <= f[:, 0].max() - m and f[:, 2].min() + m <= z <= f[:, 2].max() - m):
            return False
        for x0, x1, z0, z1 in self._obstacles():
            dx, dz = max(x0 - x, 0.0, x - x1), max(z0 - z, 0.0, z - z1)
            if np.hypot(dx, dz) < AGENT_RADIUS:
                return False
        return True

    def _reachable(self) -> list[dict]:
        g = float(self.params["gridSize"])
        f = np.asarray(self._obj("Floor|+00.00|+00.00|+00.00")["axisAlignedBoundingBox"]["cornerPoints"])
        y = float(self.md["agent"]["position"]["y"])
        xs = np.arange(np.ceil(f[:, 0].min() / g), np.floor(f[:, 0].max() / g) + 1) * g
        zs = np.arange(np.ceil(f[:, 2].min() / g), np.floor(f[:, 2].max() / g) + 1) * g
        # float32 noise as the real build reports positions (snapped back by the backend)
        return [{"x": float(np.float32(x)) + 1e-7, "y": y, "z": float(np.float32(z))}
                for x in xs for z in zs if self._free(x, z)]

    def _move_object(self, o: dict, center_xz, bottom_y: float):
        box = o["axisAlignedBoundingBox"]
        c = np.asarray(box["cornerPoints"], np.float64)
        shift = np.array([center_xz[0] - box["center"]["x"], bottom_y - c[:, 1].min(), center_xz[1] - box["center"]["z"]])
        box["cornerPoints"] = (c + shift).tolist()
        for k, d in (("x", 0), ("y", 1), ("z", 2)):
            box["center"][k] += float(shift[d])
            o["position"][k] += float(shift[d])
        old = o.get("parentReceptacles") or []
        new = self._support(o)
        for r in self.md["objects"]:
            ids = r.get("receptacleObjectIds") or []
            if r["objectId"] in old and o["objectId"] in ids:
                ids.remove(o["objectId"])
            if r["objectId"] in new:
                r["receptacleObjectIds"] = ids + [o["objectId"]]
        o["parentReceptacles"] = new

    def _support(self, o: dict) -> list[str]:
        c = np.asarray(o["axisAlignedBoundingBox"]["cornerPoints"], np.float64)
        cx, cz, bottom = c[:, 0].mean(), c[:, 2].mean(), c[:, 1].min()
        best = None
        for r in self.md["objects"]:
            if not r["receptacle"] or r is o:
                continue
            rc = np.asarray(r["axisAlignedBoundingBox"]["cornerPoints"], np.float64)
            if rc[:, 0].min() <= cx <= rc[:, 0].max() and rc[:, 2].min() <= cz <= rc[:, 2].max() \
                    and abs(rc[:, 1].max() - bottom) < 0.05:
                best = r["objectId"]
        return [best] if best else []

    # -- actions ------------------------------------------------------------------------------
    def _a_Pass(self):
        return None

    _a_Done = _a_Pass

    def _a_GetReachablePositions(self):
        return self._reachable()

    def _a_Teleport(self, position=None, rotation=None, horizon=None, standing=True):
        ag = self.md["agent"]
        p = position or ag["position"]
        if not self._free(float(p["x"]), float(p["z"])):
            raise _Failed(f"Teleport failed: position {p} is not a valid agent position")
        ag["position"] = {"x": float(p["x"]), "y": ag["position"]["y"], "z": float(p["z"])}
        if rotation is not None:
            ag["rotation"] = {"x": 0.0, "y": float(rotation["y"]) % 360.0, "z": 0.0}
        if horizon is not None:
            ag["cameraHorizon"] = float(horizon)
        self._camera_follows()

    def _a_TeleportFull(self, position, rotation, horizon, standing=True):
        self._a_Teleport(position, rotation, horizon, standing)

    def _move(self, action, moveMagnitude=None):
        ag = self.md["agent"]
        m = float(self.params["gridSize"] if moveMagnitude is None else moveMagnitude)
        a = np.deg2rad(ag["rotation"]["y"] + _AXES[action])  # rotation.y: clockwise from +z
        x, z = ag["position"]["x"] + m * np.sin(a), ag["position"]["z"] + m * np.cos(a)
        if not self._free(x, z):
            raise _Failed("Collided with: CounterTop")
        ag["position"]["x"], ag["position"]["z"] = float(x), float(z)
        self._camera_follows()

    def _a_MoveAhead(self, moveMagnitude=None):
        self._move("MoveAhead", moveMagnitude)

    def _a_MoveBack(self, moveMagnitude=None):
        self._move("MoveBack", moveMagnitude)

    def _a_RotateLeft(self, degrees=None):
        r = self.md["agent"]["rotation"]
        r["y"] = (r["y"] - float(self.params["rotateStepDegrees"] if degrees is None else degrees)) % 360.0

    def _a_RotateRight(self, degrees=None):
        r = self.md["agent"]["rotation"]
        r["y"] = (r["y"] + float(self.params["rotateStepDegrees"] if degrees is None else degrees)) % 360.0

    def _look(self, delta):
        h = self.md["agent"]["cameraHorizon"] + delta
        if not -30.0 - 1e-6 <= h <= 60.0 + 1e-6:
            raise _Failed("can't look beyond the horizon limits", "LookUpCantExceedMax" if delta < 0
                          else "LookDownCantExceedMin")
        self.md["agent"]["cameraHorizon"] = float(h)

    def _a_LookUp(self, degrees=30.0):
        self._look(-float(degrees))

    def _a_LookDown(self, degrees=30.0):
        self._look(float(degrees))

    def _a_GetSpawnCoordinatesAboveReceptacle(self, objectId, anywhere=False):
        r = self._obj(objectId)
        if not r["receptacle"]:
            raise _Failed(f"{objectId} is not a receptacle")
        c = np.asarray(r["axisAlignedBoundingBox"]["cornerPoints"], np.float64)
        xs = np.arange(c[:, 0].min() + 0.05, c[:, 0].max() - 0.05, 0.1)
        zs = np.arange(c[:, 2].min() + 0.05, c[:, 2].max() - 0.05, 0.1)
        return [{"x": float(x), "y": float(c[:, 1].max()), "z": float(z)} for x in xs for z in zs]

    def _a_PlaceObjectAtPoint(self, objectId, position):
        o = self._obj(objectId)
        if not (o["pickupable"] or o["moveable"]):
            raise _Failed(f"{objectId} is not pickupable or moveable")
        self._move_object(o, (float(position["x"]), float(position["z"])), float(position["y"]))

    def _a_SetObjectPoses(self, objectPoses):
        listed = {p["objectName"]: p for p in objectPoses}
        keep = []
        for o in self.md["objects"]:
            if not (o["pickupable"] or o["moveable"]):
                keep.append(o)
            elif o["name"] in listed:  # AI2-THOR: movable objects not listed are removed
                p = listed[o["name"]]["position"]
                self._move_object(o, (float(p["x"]), float(p["z"])), float(p["y"]))
                o["rotation"] = dict(listed[o["name"]]["rotation"])
                keep.append(o)
        self.md["objects"] = keep

    def _a_InitialRandomSpawn(self, randomSeed=0, **_):
        rng = np.random.default_rng(int(randomSeed))
        recs = [r for r in self.md["objects"] if r["receptacle"] and not r["pickupable"] and r["objectType"] != "Floor"]
        for o in [o for o in self.md["objects"] if o["pickupable"]]:
            pts = self._a_GetSpawnCoordinatesAboveReceptacle(recs[int(rng.integers(len(recs)))]["objectId"])
            if pts:
                p = pts[int(rng.integers(len(pts)))]
                self._move_object(o, (p["x"], p["z"]), p["y"])

    def _a_AddThirdPartyCamera(self, position, rotation, fieldOfView=90.0):
        self.md["thirdPartyCameras"].append({"thirdPartyCameraId": len(self.md["thirdPartyCameras"]),
                                             "position": dict(position), "rotation": dict(rotation),
                                             "fieldOfView": float(fieldOfView)})

    def _a_UpdateThirdPartyCamera(self, thirdPartyCameraId=0, position=None, rotation=None, fieldOfView=None):
        cams = self.md["thirdPartyCameras"]
        if not 0 <= int(thirdPartyCameraId) < len(cams):
            raise _Failed(f"no third-party camera {thirdPartyCameraId}")
        cam = cams[int(thirdPartyCameraId)]
        for k, v in (("position", position), ("rotation", rotation), ("fieldOfView", fieldOfView)):
            if v is not None:
                cam[k] = dict(v) if isinstance(v, dict) else float(v)

    # -- events -------------------------------------------------------------------------------
    def _camera_follows(self):
        p = self.md["agent"]["position"]
        self.md["cameraPosition"] = {"x": p["x"], "y": p["y"] + CAMERA_OFFSET, "z": p["z"]}

    def _paint(self, position: dict, yaw_unity: float, pitch: float, fov: float):
        """``(rgb, depth, ids)`` images (row 0 at the top) of a camera, from the objects' boxes."""
        W, H = int(self.md["screenWidth"]), int(self.md["screenHeight"])
        K = intrinsics_from_fov(W, H, fov)
        T = yaw_pitch_pose(unity_to_world(position), 90.0 - yaw_unity, pitch)
        rgb = np.zeros((H, W, 3), np.uint8)
        depth = np.zeros((H, W), np.float32)
        colour = {c["name"]: c["color"] for c in self.md["colors"]}
        boxes = []
        for o in self.md["objects"]:
            if o["objectType"] == "Floor":
                continue
            pc = world_to_camera(unity_to_world(np.asarray(o["axisAlignedBoundingBox"]["cornerPoints"])), T)
            if pc[:, 2].min() <= NEAR:
                continue
            uv = (pc[:, :2] / pc[:, 2:3]) @ K[:2, :2].T + K[:2, 2]
            u0, v0 = np.clip(np.floor(uv.min(0)), 0, [W, H]).astype(int)
            u1, v1 = np.clip(np.ceil(uv.max(0)), 0, [W, H]).astype(int)
            if u1 > u0 and v1 > v0:
                boxes.append((float(pc[:, 2].mean()), (u0, u1, v0, v1), colour[o["objectId"]]))
        for d, (u0, u1, v0, v1), col in sorted(boxes, key=lambda b: -b[0]):
            rgb[v0:v1, u0:u1] = col
            depth[v0:v1, u0:u1] = d
        return rgb, depth, rgb.copy()

    def _emit(self, action, ok, message, ret, code=None):
        md = self.md
        md.update(lastAction=action, lastActionSuccess=bool(ok), errorMessage=message, errorCode=code,
                  actionReturn=copy.deepcopy(ret))
        vd = float(self.params["visibilityDistance"])
        cam = unity_to_world(md["cameraPosition"])
        for o in md["objects"]:
            o["distance"] = float(np.linalg.norm(unity_to_world(o["position"]) - cam))
        ev = Event(copy.deepcopy(md))
        ag = md["agent"]
        rgb, depth, ids = self._paint(md["cameraPosition"], ag["rotation"]["y"], ag["cameraHorizon"], md["fov"])
        seen = {tuple(int(v) for v in c) for c in np.unique(ids.reshape(-1, 3), axis=0)}
        for o in ev.metadata["objects"]:
            o["visible"] = tuple(ev.object_id_to_color.get(o["objectId"], ())) in seen and o["distance"] <= vd
        depth_kw = dict(depth_format=DepthFormat.Meters, camera_near_plane=NEAR, camera_far_plane=FAR)
        ev.add_image(_raw(rgb))
        if self.params["renderDepthImage"]:
            ev.add_image_depth(_raw(depth / (FAR - NEAR)), **depth_kw)
        if self.params["renderInstanceSegmentation"]:
            ev.add_image_ids(_raw(ids))
        for c in md["thirdPartyCameras"]:
            trgb, tdepth, tids = self._paint(c["position"], c["rotation"]["y"], c["rotation"]["x"], c["fieldOfView"])
            ev.add_third_party_camera_image(_raw(trgb))
            if self.params["renderDepthImage"]:
                ev.add_third_party_image_depth(_raw(tdepth / (FAR - NEAR)), **depth_kw)
            if self.params["renderInstanceSegmentation"]:
                ev.add_third_party_image_ids(_raw(tids))
        self.last_event = ev
        return ev


class _Failed(Exception):
    """An action that ran and failed (lastActionSuccess False, no exception from step)."""

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        self.code = code


def _raw(img: np.ndarray) -> bytes:
    """An image as Unity sends it: rows bottom-up."""
    return np.ascontiguousarray(np.flipud(img)).tobytes()
