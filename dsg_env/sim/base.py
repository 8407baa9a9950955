"""The one simulator interface everything above ``sim/`` uses, and its value types.

Conventions (see ``dsg_env.geometry``): world frame z up, metres; ``Frame.T_wc`` OpenCV camera to
world; object ids AI2-THOR style ``Type|+x.xx|+y.yy|+z.zz`` from the initial position in Unity
coordinates, stable when the object moves.

Instance ids: every object, including the structural surfaces, has an instance id >= 1;
``Frame.instance`` is 0 only where a ray hits nothing (through the door gap). The structural
surfaces are objects of type ``Floor``, ``Wall`` and ``Ceiling`` (``SimObject.structural``), so
perception can ignore them by type.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from dsg_env.geometry import AABB, Frame
from dsg_env.sim.scenes import floorplan_kind

__all__ = ["EmbodiedSimulator", "Relocation", "RelocationConfig", "RoomInfo", "scene_kind", "SimConfig",
           "SimObject", "StepResult", "STRUCTURAL_TYPES"]

STRUCTURAL_TYPES = ("Floor", "Wall", "Ceiling")


@dataclass
class SimObject:
    """Ground truth of one object, in the project's z-up world frame.

    Attributes:
        object_id: ``Type|+x.xx|+y.yy|+z.zz`` (Unity coordinates of the initial position).
        object_type: AI2-THOR type.
        instance_id: the object's id in ``Frame.instance``.
        position: ``[3]`` world position (centre of the object's local box), metres.
        yaw_deg: heading about world +z, degrees.
        aabb: world axis-aligned box.
        parent_receptacles: ids of the receptacles it rests on or in.
        receptacle_object_ids: ids of the objects resting on or in it.
        pickupable, moveable, receptacle: AI2-THOR flags.
        visible: whether it covers at least one pixel of the current frame.
        inside: True when it rests inside its parent (a shelf level, cabinet, basin) rather than on it.
        structural: Floor / Wall / Ceiling.
    """

    object_id: str
    object_type: str
    instance_id: int
    position: np.ndarray
    yaw_deg: float
    aabb: AABB
    parent_receptacles: list[str] = field(default_factory=list)
    receptacle_object_ids: list[str] = field(default_factory=list)
    pickupable: bool = False
    moveable: bool = False
    receptacle: bool = False
    visible: bool = False
    inside: bool = False
    structural: bool = False


@dataclass
class StepResult:
    """Outcome of :meth:`EmbodiedSimulator.step`.

    Attributes:
        success: AI2-THOR's ``lastActionSuccess``.
        error_message: AI2-THOR-style ``errorMessage`` ("" on success).
        frame: the observation after the action.
        action_return: AI2-THOR's ``actionReturn`` (e.g. reachable positions), or None.
        error_code: AI2-THOR's ``errorCode``: None on success and for an action that ran and
            failed (a collision), else e.g. ``InvalidAction``, ``MissingArguments``, ``InvalidArgument``.
    """

    success: bool
    error_message: str
    frame: Frame
    action_return: object = None
    error_code: str | None = None


@dataclass
class RoomInfo:
    """Static description of the current room.

    Attributes:
        kind: "kitchen", "living_room", "bedroom" or "bathroom".
        bounds: world box of the room including walls.
        receptacles: ids of the receptacle furniture.
        occupancy: ``[rows, cols]`` bool top-down grid, True where the agent cannot stand
            (row ``i`` covers y in ``[origin_y + i*res, ...)``, column ``j`` covers x).
        occupancy_origin: ``[2]`` world (x, y) of cell (0, 0)'s corner.
        occupancy_resolution: metres per cell.
    """

    kind: str
    bounds: AABB
    receptacles: list[str]
    occupancy: np.ndarray
    occupancy_origin: np.ndarray
    occupancy_resolution: float


@dataclass
class RelocationConfig:
    """Settings of random relocation (both backends).

    Attributes:
        max_objects: upper bound on relocated objects per event (the paper's Dyn-THOR: up to ten).
        min_objects: lower bound (when enough movable objects exist).
        reach_distance: a target point must lie within this horizontal distance (m) of a reachable
            agent position (None disables the check).
        tries_per_object: receptacle draws per object before giving up on it.
    """

    max_objects: int = 10
    min_objects: int = 1
    reach_distance: float | None = 1.5
    tries_per_object: int = 12


@dataclass
class Relocation:
    """One moved object (world frame)."""

    object_id: str
    object_type: str
    from_receptacle: str | None
    to_receptacle: str
    old_position: np.ndarray
    new_position: np.ndarray
    old_yaw: float
    new_yaw: float
    inside: bool

    def to_dict(self) -> dict:
        return {"objectId": self.object_id, "objectType": self.object_type, "fromReceptacle": self.from_receptacle,
                "toReceptacle": self.to_receptacle, "oldPosition": self.old_position.tolist(),
                "newPosition": self.new_position.tolist(), "oldYaw": self.old_yaw, "newYaw": self.new_yaw,
                "inside": self.inside}


@dataclass
class SimConfig:
    """The camera and agent settings every backend has (AI2-THOR's defaults).

    Attributes:
        width, height, fov: image size and vertical field of view (degrees).
        grid_size: move step (m).
        rotate_step: RotateLeft/Right default degrees.
        horizon_step: LookUp/LookDown default degrees.
        min_horizon, max_horizon: camera pitch limits (positive looks down).
        agent_height: agent position height above the floor (m; AI2-THOR's agent y 0.901 on a floor at 0).
        camera_height: camera above the agent position (m; AI2-THOR's default agent: 0.675).
        visibility_distance: AI2-THOR's ``visible`` distance (m).
    """

    width: int = 300
    height: int = 300
    fov: float = 90.0
    grid_size: float = 0.25
    rotate_step: float = 90.0
    horizon_step: float = 30.0
    min_horizon: float = -30.0
    max_horizon: float = 60.0
    agent_height: float = 0.9
    camera_height: float = 0.675
    visibility_distance: float = 1.5

    def validate(self):
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got width={self.width}, height={self.height}")
        if not (0.0 < float(self.fov) < 180.0):
            raise ValueError(f"fieldOfView must be in (0, 180) degrees, got {self.fov}")
        if self.grid_size <= 0:
            raise ValueError(f"gridSize must be positive, got {self.grid_size}")
        if self.rotate_step <= 0 or self.horizon_step <= 0:
            raise ValueError("rotateStepDegrees and the horizon step must be positive")
        if not self.min_horizon <= 0.0 <= self.max_horizon:
            raise ValueError(f"horizon limits must enclose 0, got [{self.min_horizon}, {self.max_horizon}]")
        return self

    @property
    def camera_z(self) -> float:
        """Camera height above the floor (m)."""
        return float(self.agent_height + self.camera_height)


@runtime_checkable
class EmbodiedSimulator(Protocol):
    """A posed RGB-D simulator with an agent and ground-truth objects: everything ``envs/`` and the
    tasks call, implemented by the built-in simulator and the AI2-THOR backend (``sim/thor.py``).

    Subclass it to have the methods checked at instantiation (both backends do); any other object
    with these members passes ``isinstance(obj, EmbodiedSimulator)``.

    Attributes:
        config: the camera and agent settings (a :class:`SimConfig`).
        scene_name: the scene of the last ``reset``; ``seed``: its layout seed (None: canonical).
        agent_xy: ``[2]`` world position of the agent's base; ``agent_yaw``: heading (degrees,
            counter-clockwise from world +x); ``horizon``: camera pitch (degrees, positive looks down).
        scene_version: changes whenever an object moves, appears or disappears.
    """

    config: SimConfig
    scene_name: str
    seed: int | None
    agent_xy: np.ndarray
    agent_yaw: float
    horizon: float
    scene_version: int

    @abc.abstractmethod
    def reset(self, scene: str, seed: int | None = None) -> Frame:
        """Load ``scene`` (e.g. ``"FloorPlan1"``); ``seed`` re-generates or re-spawns it. Returns the first frame."""

    @abc.abstractmethod
    def step(self, action: str, **kwargs) -> StepResult:
        """Run an AI2-THOR action (``MoveAhead``, ``RotateLeft``, ``LookDown``, ``Pass`` ...) with its
        defaults from :attr:`config`; a failure is reported in the result, never raised."""

    @abc.abstractmethod
    def teleport(self, xy, yaw_deg: float | None = None, horizon: float | None = None) -> StepResult:
        """Put the agent at world ``xy`` ``[2]`` (None values keep heading / pitch)."""

    @abc.abstractmethod
    def frame(self) -> Frame:
        """The current observation."""

    @abc.abstractmethod
    def camera_pose(self) -> np.ndarray:
        """``T_wc`` of the agent's camera now."""

    @abc.abstractmethod
    def render_pose(self, T_wc: np.ndarray, want_rgb: bool = True) -> Frame:
        """Render a yaw-pitch camera pose without moving the agent (same size and intrinsics)."""

    def instance_in_view(self, T_wc: np.ndarray, instance_id: int, box=None) -> bool:
        """Whether :meth:`render_pose` of ``T_wc`` shows a pixel of ``instance_id``; ``box``: the
        instance's world AABB, which a backend may use to render less (the answer is the same)."""
        return bool(np.any(self.render_pose(T_wc, want_rgb=False).instance == int(instance_id)))

    @abc.abstractmethod
    def objects(self) -> list[SimObject]:
        """Ground truth of every enabled object (structural surfaces included, flagged)."""

    @abc.abstractmethod
    def set_object_poses(self, poses: list[dict]) -> StepResult:
        """Move objects: each dict has ``objectId``, ``position`` (world [3] or AI2-THOR Unity dict)
        and optionally ``yaw_deg`` / ``rotation``; objects not listed stay where they are."""

    @abc.abstractmethod
    def relocate(self, n: int | None = None, seed: int = 0) -> list[Relocation]:
        """A random relocation event: up to ``n`` movable objects (None: a random count in
        ``RelocationConfig``'s range) to other receptacles; returns the moves."""

    @abc.abstractmethod
    def reachable_positions(self) -> np.ndarray:
        """``[N, 3]`` world positions (agent base) the agent can stand at, on a ``grid_size`` lattice."""

    @abc.abstractmethod
    def object_points(self, object_id: str, n: int = 256, seed: int = 0) -> np.ndarray:
        """``[n, 3]`` points sampled uniformly on the object's surface, world frame."""

    @abc.abstractmethod
    def room_info(self) -> RoomInfo:
        """Kind, bounds, receptacles and the top-down occupancy grid of the current room."""

    def close(self) -> None:
        """Release resources (no-op by default)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---------------------------------------------------------------------------------------------
# Scene names
# ---------------------------------------------------------------------------------------------
def scene_kind(scene: str) -> tuple[str, int]:
    """Room kind and index of an AI2-THOR scene name.

    ``FloorPlan1..30`` are kitchens, ``201..230`` living rooms, ``301..330`` bedrooms and
    ``401..430`` bathrooms (``_physics`` suffixes are accepted).

    Raises:
        ValueError: for any other name.
    """
    name = str(scene)
    base = name[: -len("_physics")] if name.endswith("_physics") else name
    if base.startswith("FloorPlan") and base[len("FloorPlan"):].isdigit():
        n = int(base[len("FloorPlan"):])
        if (kind := floorplan_kind(n)) is not None:
            return kind, n
    raise ValueError(f"unknown scene {scene!r}: expected FloorPlan1..30 (kitchens), FloorPlan201..230 "
                     "(living rooms), FloorPlan301..330 (bedrooms) or FloorPlan401..430 (bathrooms)")
