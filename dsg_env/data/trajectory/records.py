"""The trajectory planner's settings (:class:`TrajectoryConfig`), its targets (:class:`ViewTarget`)
and what it returns (:class:`KeyPose`, :class:`Trajectory`); the planning: :mod:`dsg_env.data.trajectory`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from dsg_env.geometry import yaw_pitch_pose

__all__ = ["KeyPose", "Trajectory", "TrajectoryConfig", "ViewTarget"]


@dataclass(frozen=True)
class TrajectoryConfig:
    """Settings of the trajectory planner (the steps: :mod:`dsg_env.data.trajectory`).

    Attributes:
        keyframes: keyframes per stage.
        frames_per_visit: keyframes of one visit (a yaw sweep centred on the target).
        sweep_deg: half-width of the sweep.
        min_transit_fraction: share of the keyframes kept for the walk between visits.
        view_distance: horizontal camera-to-target distance range of a visit (m).
        ideal_distance: preferred viewing distance (m).
        points_per_target: surface points per target.
        min_point_fraction: covered: unoccluded, in-image fraction of the target's points.
        min_extent_px: covered: pixel span of those points.
        candidates_per_target: candidate visit positions per target.
        transit_horizon: camera pitch while walking (degrees, positive down).
        rotate_step_deg, horizon_step_deg: largest turn / pitch change between path poses.
        horizon_limits: allowed pitch range (AI2-THOR: [-30, 60]).
        rotation_weight: metres per radian in the motion measure of keyframe spacing.
        occlusion_tol: metres (plus 1 % of the distance) a ray may stop short of a point.
        weights: greedy weight of a needed keyframe per target kind.
        max_rounds: extra planning rounds for places seen too rarely.
        cover_rounds: once every target is covered, the greedy starts another round (all needs
            again) while the visit budget lasts, up to this many rounds in all.
    """

    keyframes: int = 80
    frames_per_visit: int = 3
    sweep_deg: float = 20.0
    min_transit_fraction: float = 0.2
    view_distance: tuple[float, float] = (0.5, 2.5)
    ideal_distance: float = 1.2
    points_per_target: int = 48
    min_point_fraction: float = 0.15
    min_extent_px: float = 4.0
    candidates_per_target: int = 8
    transit_horizon: float = 15.0
    rotate_step_deg: float = 30.0
    horizon_step_deg: float = 30.0
    horizon_limits: tuple[float, float] = (-30.0, 60.0)
    rotation_weight: float = 0.3
    occlusion_tol: float = 0.03
    weights: dict = field(default_factory=lambda: {"place": 100.0, "receptacle": 5.0, "object": 1.0})
    max_rounds: int = 3
    cover_rounds: int = 3

    def validate(self) -> TrajectoryConfig:
        if int(self.keyframes) < 2:
            raise ValueError(f"keyframes must be >= 2, got {self.keyframes}")
        if int(self.frames_per_visit) < 1:
            raise ValueError(f"frames_per_visit must be >= 1, got {self.frames_per_visit}")
        if not (0.0 <= self.min_transit_fraction < 1.0):
            raise ValueError(f"min_transit_fraction must be in [0, 1), got {self.min_transit_fraction}")
        lo, hi = self.view_distance
        if not (0.0 < lo < hi):
            raise ValueError(f"view_distance must be (lo, hi) with 0 < lo < hi, got {self.view_distance}")
        if self.rotate_step_deg <= 0 or self.horizon_step_deg <= 0:
            raise ValueError("rotate_step_deg and horizon_step_deg must be positive")
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["view_distance"] = list(self.view_distance)
        d["horizon_limits"] = list(self.horizon_limits)
        return d


@dataclass
class ViewTarget:
    """Something the trajectory must look at.

    Attributes:
        name: unique name (``"old:<objectId>"``, ``"receptacle:<objectId>"`` ...).
        kind: ``"place"``, ``"receptacle"`` or ``"object"``.
        points: ``[n, 3]`` world points on it.
        states: indices of the scene states in which the points must be unoccluded.
        need: keyframes that must cover it.
    """

    name: str
    kind: str
    points: np.ndarray
    states: tuple[int, ...] = (0,)
    need: int = 1

    @property
    def center(self) -> np.ndarray:
        return (self.points.min(0) + self.points.max(0)) / 2


@dataclass(frozen=True)
class KeyPose:
    """One keyframe pose: agent base ``position`` [3], ``yaw_deg`` (world, about +z, 0 = +x),
    ``horizon_deg`` (pitch, positive down), ``kind`` (``view`` / ``transit`` / ``turn``) and the
    visit ``target`` name for view frames."""

    position: tuple[float, float, float]
    yaw_deg: float
    horizon_deg: float
    kind: str
    target: str | None = None

    def T_wc(self, camera_height: float) -> np.ndarray:
        cam = np.asarray(self.position, np.float64) + np.array([0.0, 0.0, camera_height])
        return yaw_pitch_pose(cam, self.yaw_deg, self.horizon_deg)

    def to_dict(self) -> dict:
        return {"position": list(self.position), "yaw_deg": self.yaw_deg, "horizon_deg": self.horizon_deg,
                "kind": self.kind, "target": self.target}


@dataclass
class Trajectory:
    """A planned trajectory.

    Attributes:
        keyframes: the keyframe poses, in path order.
        visits: ``(position index, target name)`` of each visit, in tour order.
        predicted: target name -> number of keyframes predicted to cover it (ray casting).
        unmet: target names (places) covered by fewer than their ``need`` keyframes.
        path_length: metres walked.
        dense_poses: number of poses on the dense path the keyframes were taken from.
    """

    keyframes: list[KeyPose]
    visits: list[tuple[int, str]]
    predicted: dict[str, int]
    unmet: list[str]
    path_length: float
    dense_poses: int
