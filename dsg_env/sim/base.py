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

import numpy as np

from dsg_env.geometry import AABB, Frame
from dsg_env.sim.scenes import floorplan_kind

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
    """Outcome of :meth:`Simulator.step`.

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


class Simulator(abc.ABC):
    """A posed RGB-D simulator with ground-truth objects (built-in or AI2-THOR)."""

    @abc.abstractmethod
    def reset(self, scene: str, seed: int | None = None) -> Frame:
        """Load ``scene`` (e.g. ``"FloorPlan1"``); ``seed`` re-generates or re-spawns it. Returns the first frame."""

    @abc.abstractmethod
    def step(self, action: str, **kwargs) -> StepResult:
        """Run an AI2-THOR action (``MoveAhead``, ``RotateLeft``, ``Teleport`` ...)."""

    @abc.abstractmethod
    def frame(self) -> Frame:
        """The current observation."""

    @abc.abstractmethod
    def objects(self) -> list[SimObject]:
        """Ground truth of every enabled object (structural surfaces included, flagged)."""

    @abc.abstractmethod
    def set_object_poses(self, poses: list[dict]) -> StepResult:
        """Move objects: each dict has ``objectId``, ``position`` (world [3] or AI2-THOR Unity dict)
        and optionally ``yaw_deg`` / ``rotation``; AI2-THOR semantics (objects not listed stay)."""

    @abc.abstractmethod
    def reachable_positions(self) -> np.ndarray:
        """``[N, 3]`` world positions (agent base) the agent can stand at."""

    @abc.abstractmethod
    def object_points(self, object_id: str, n: int = 256, seed: int = 0) -> np.ndarray:
        """``[n, 3]`` points sampled uniformly on the object's surface, world frame."""

    @abc.abstractmethod
    def room_info(self) -> RoomInfo:
        """Kind, bounds, receptacles and the top-down occupancy grid of the current room."""

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op by default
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
