"""Geometric conventions of dsg-env, in one place.

- World frame: right-handed, metres, **z up**. AI2-THOR's Unity frame (left-handed, y up) maps
  to it by ``(x, y, z)_unity -> (x, z, y)_world`` (swapping two axes turns left- into right-handed).
- Camera: OpenCV axes (x right, y down, z forward). A pose ``T_wc`` is a 4x4 float64
  camera-to-world matrix; ``T_cw = inv(T_wc)`` is the world-to-camera "viewmat" of gsplat.
- Intrinsics ``K``: 3x3 pinhole. AI2-THOR's ``fieldOfView`` is vertical:
  ``fy = (H/2)/tan(vfov/2)``, ``fx = fy``, ``cx = W/2``, ``cy = H/2``.
- Depth: float32 metres, planar z-depth, 0 where invalid.
- Images: row 0 at the top.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AABB",
    "TELEPORTED",
    "Frame",
    "aabb_from_points",
    "backproject",
    "box_iou_3d",
    "box_iou_matrix",
    "camera_to_world",
    "check_rigid",
    "intrinsics_from_fov",
    "invert_pose",
    "look_at",
    "project",
    "unity_to_world",
    "voxel_downsample",
    "voxel_keys",
    "world_to_camera",
    "world_to_unity",
    "yaw_pitch_of",
    "yaw_pitch_pose",
]


# ---------------------------------------------------------------------------------------------
# Intrinsics
# ---------------------------------------------------------------------------------------------
def intrinsics_from_fov(width: int, height: int, vfov_deg: float) -> np.ndarray:
    """Pinhole ``K`` from a vertical field of view, as AI2-THOR defines ``fieldOfView``.

    Args:
        width: image width W in pixels (> 0).
        height: image height H in pixels (> 0).
        vfov_deg: vertical field of view in degrees, in (0, 180).

    Returns:
        ``[3, 3]`` float64 ``K`` with ``fx = fy = (H/2)/tan(vfov/2)``, ``cx = W/2``, ``cy = H/2``.
    """
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"image size must be positive, got width={width}, height={height}")
    if not (0.0 < float(vfov_deg) < 180.0):
        raise ValueError(f"field of view must be in (0, 180) degrees, got {vfov_deg}")
    fy = (height / 2.0) / np.tan(np.deg2rad(vfov_deg) / 2.0)
    return np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]], dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------------------------
_EYE3 = np.eye(3)
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def check_rigid(T: np.ndarray, name: str = "pose", atol: float = 1e-4) -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64.

    Raises:
        ValueError: naming ``name`` when the shape is wrong, values are not finite, the rotation
            is not orthonormal with determinant +1, or the last row is not ``[0, 0, 0, 1]``.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains NaN or inf")
    R = T[:3, :3]
    # max-abs tests instead of np.allclose / np.linalg.det: the env checks every step's pose, and
    # those two were ~0.6 ms of a ~4 ms oracle step (cProfile, 1000 steps)
    det = float(R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1]) - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
                + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))
    if float(np.abs(R @ R.T - _EYE3).max()) > atol or abs(det - 1.0) > atol:
        raise ValueError(f"{name} is not a rigid transform (rotation part is not orthonormal with det +1)")
    if float(np.abs(T[3] - _LAST_ROW).max()) > atol:
        raise ValueError(f"{name} last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (``R^T``, ``-R^T t``)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV-convention ``T_wc`` of a camera at ``eye`` looking at ``target`` (z forward, y down)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    nz = np.linalg.norm(z)
    if nz < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z /= nz
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)  # camera x = forward x up points right when up is world-up
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def yaw_pitch_pose(position, yaw_deg: float, pitch_deg: float = 0.0) -> np.ndarray:
    """``T_wc`` of a camera at ``position`` with a heading and a downward pitch.

    Args:
        position: camera centre in the world frame (metres, z up).
        yaw_deg: heading, counter-clockwise from world +x about +z (0 = looking along +x).
        pitch_deg: rotation of the view downward in degrees (AI2-THOR's ``cameraHorizon``:
            positive looks down).
    """
    yaw, pitch = np.deg2rad(yaw_deg), np.deg2rad(pitch_deg)
    cy, sy, cp, sp = float(np.cos(yaw)), float(np.sin(yaw)), float(np.cos(pitch)), float(np.sin(pitch))
    f0, f1, f2 = cy * cp, sy * cp, -sp  # forward
    r0, r1, r2 = sy, -cy, 0.0  # right
    # down = forward x right, written out term by term as np.cross computes it (same bits; np.cross
    # and the array building were ~0.4 ms of an env step)
    T = np.array([[r0, f1 * r2 - f2 * r1, f0, 0.0], [r1, f2 * r0 - f0 * r2, f1, 0.0],
                  [r2, f0 * r1 - f1 * r0, f2, 0.0], [0.0, 0.0, 0.0, 1.0]])
    T[:3, 3] = np.asarray(position, dtype=np.float64)
    return T


def yaw_pitch_of(T_wc: np.ndarray, atol: float = 1e-4) -> tuple[np.ndarray, float, float]:
    """Inverse of :func:`yaw_pitch_pose`: ``(position [3], yaw_deg, pitch_deg)`` of a camera pose.

    Raises:
        ValueError: the pose is rolled (its x axis is not horizontal) or looks straight up or down.
    """
    T = np.asarray(T_wc, dtype=np.float64)
    fwd, right = T[:3, 2], T[:3, 0]
    if abs(right[2]) > atol or np.hypot(fwd[0], fwd[1]) < atol:
        raise ValueError("pose is not a yaw-pitch camera (rolled, or looking straight up/down)")
    yaw = float(np.rad2deg(np.arctan2(fwd[1], fwd[0]))) % 360.0
    pitch = float(np.rad2deg(-np.arcsin(np.clip(fwd[2], -1.0, 1.0))))
    return T[:3, 3].copy(), yaw, pitch


def world_to_camera(points_w: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """Transform ``[N, 3]`` world points into the camera frame of ``T_wc``."""
    T_cw = invert_pose(T_wc)
    return np.asarray(points_w, dtype=np.float64) @ T_cw[:3, :3].T + T_cw[:3, 3]


def camera_to_world(points_c: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """Transform ``[N, 3]`` camera-frame points into the world frame."""
    T_wc = np.asarray(T_wc, dtype=np.float64)
    return np.asarray(points_c, dtype=np.float64) @ T_wc[:3, :3].T + T_wc[:3, 3]


# ---------------------------------------------------------------------------------------------
# Projection and back-projection
# ---------------------------------------------------------------------------------------------
def project(points_w: np.ndarray, K: np.ndarray, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to pixels.

    Args:
        points_w: ``[N, 3]`` world points.
        K: ``[3, 3]`` intrinsics.
        T_wc: ``[4, 4]`` camera-to-world pose.

    Returns:
        ``(uv [N, 2], z [N])``: pixel coordinates (pixel centres at integer + 0.5 convention of
        ``K``) and camera-frame depth. Points with ``z <= 0`` get ``uv = nan``.
    """
    pc = world_to_camera(points_w, T_wc)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z


def backproject(
    depth: np.ndarray,
    K: np.ndarray,
    T_wc: np.ndarray,
    mask: np.ndarray | None = None,
    stride: int = 1,
    return_pixels: bool = False,
):
    """Back-project planar depth to world points.

    Pixel ``(row r, col c)`` is taken at its centre ``(c + 0.5, r + 0.5)``, the same convention the
    renderers use, so ``project(backproject(...))`` returns the pixel centres.

    Args:
        depth: ``[H, W]`` float depth in metres, 0 (or non-finite) where invalid.
        K: ``[3, 3]`` intrinsics.
        T_wc: ``[4, 4]`` camera-to-world pose.
        mask: optional ``[H, W]`` bool mask of pixels to keep.
        stride: keep every ``stride``-th row and column.
        return_pixels: also return the ``[N, 2]`` integer (row, col) of each point.

    Returns:
        ``[N, 3]`` float64 world points (and the pixels when asked).
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be [H, W], got shape {depth.shape}")
    H, W = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != depth.shape:
            raise ValueError(f"mask shape {mask.shape} does not match depth shape {depth.shape}")
        valid &= mask
    if stride > 1:
        sub = np.zeros_like(valid)
        sub[::stride, ::stride] = True
        valid &= sub
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols].astype(np.float64)
    x = (cols + 0.5 - K[0, 2]) / K[0, 0] * z
    y = (rows + 0.5 - K[1, 2]) / K[1, 1] * z
    pts = camera_to_world(np.stack([x, y, z], axis=1), T_wc)
    if return_pixels:
        return pts, np.stack([rows, cols], axis=1)
    return pts


# ---------------------------------------------------------------------------------------------
# AI2-THOR (Unity) <-> world
# ---------------------------------------------------------------------------------------------
def unity_to_world(p) -> np.ndarray:
    """Unity ``(x, y, z)`` (y up, left-handed) -> world ``(x, z, y)`` (z up, right-handed).

    Accepts a dict with keys x, y, z, a ``[3]`` or an ``[N, 3]`` array.
    """
    if isinstance(p, dict):
        p = [p["x"], p["y"], p["z"]]
    a = np.asarray(p, dtype=np.float64)
    return a[..., [0, 2, 1]]


def world_to_unity(p) -> np.ndarray:
    """Inverse of :func:`unity_to_world` (the same axis swap)."""
    a = np.asarray(p, dtype=np.float64)
    return a[..., [0, 2, 1]]


# ---------------------------------------------------------------------------------------------
# Axis-aligned boxes
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AABB:
    """Axis-aligned 3D box in the world frame: ``min`` and ``max`` corners, metres."""

    min: np.ndarray
    max: np.ndarray

    def __post_init__(self):
        lo = np.asarray(self.min, dtype=np.float64).reshape(3)
        hi = np.asarray(self.max, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("AABB corners must be finite")
        if np.any(hi < lo):
            raise ValueError(f"AABB max {hi.tolist()} is below min {lo.tolist()}")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)

    @classmethod
    def from_center_size(cls, center, size) -> AABB:
        c, s = np.asarray(center, dtype=np.float64), np.asarray(size, dtype=np.float64)
        if np.any(s < 0):
            raise ValueError(f"AABB size must be non-negative, got {s.tolist()}")
        return cls(c - s / 2, c + s / 2)

    @property
    def center(self) -> np.ndarray:
        return (self.min + self.max) / 2

    @property
    def size(self) -> np.ndarray:
        return self.max - self.min

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))

    def corners(self) -> np.ndarray:
        """``[8, 3]`` corners, x fastest."""
        idx = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)])
        return np.where(idx == 0, self.min, self.max)

    def expand(self, margin: float) -> AABB:
        return AABB(self.min - margin, self.max + margin)

    def contains(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return np.all((p >= self.min - tol) & (p <= self.max + tol), axis=-1)

    def to_dict(self) -> dict:
        return {"min": self.min.tolist(), "max": self.max.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> AABB:
        return cls(d["min"], d["max"])


def aabb_from_points(points: np.ndarray) -> AABB:
    """Tight axis-aligned box of ``[N, 3]`` points (N >= 1, finite)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got shape {p.shape}")
    if len(p) == 0:
        raise ValueError("cannot build an AABB from zero points")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    return AABB(p.min(axis=0), p.max(axis=0))


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """One int64 key per point: its voxel on a grid anchored at the origin (21 bits a coordinate: +-10 km at 1 cm).

    Raises:
        ValueError: for points more than ``2**20`` voxels from the origin.
    """
    ijk = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64) + (1 << 20)
    if len(ijk) and (ijk.min() < 0 or ijk.max() >= (1 << 21)):
        raise ValueError(f"points span more than 2**20 voxels of {voxel} m from the origin")
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point per occupied voxel of a grid anchored at the origin: the mean of its points.

    The grid does not move as a cloud grows (open3d's ``voxel_down_sample`` anchors it at the cloud's
    minimum), so downsampling a growing cloud again keeps every voxel where it was. ``voxel <= 0``
    returns the points unchanged.
    """
    p = np.asarray(points, dtype=np.float64)
    if voxel <= 0 or len(p) == 0:
        return p
    _, inv, counts = np.unique(voxel_keys(p, voxel), return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inv, weights=p[:, k], minlength=len(counts)) for k in range(3)], axis=1)
    return out / counts[:, None]


def box_iou_matrix(mins_a, maxs_a, mins_b, maxs_b) -> np.ndarray:
    """Pairwise 3D IoU of axis-aligned boxes: ``[A, 3]`` x ``[B, 3]`` corners -> ``[A, B]``."""
    mins_a, maxs_a = np.atleast_2d(mins_a).astype(np.float64), np.atleast_2d(maxs_a).astype(np.float64)
    mins_b, maxs_b = np.atleast_2d(mins_b).astype(np.float64), np.atleast_2d(maxs_b).astype(np.float64)
    lo = np.maximum(mins_a[:, None, :], mins_b[None, :, :])
    hi = np.minimum(maxs_a[:, None, :], maxs_b[None, :, :])
    inter = np.prod(np.clip(hi - lo, 0.0, None), axis=-1)
    va = np.prod(maxs_a - mins_a, axis=-1)[:, None]
    vb = np.prod(maxs_b - mins_b, axis=-1)[None, :]
    union = va + vb - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return iou


def box_iou_3d(a: AABB, b: AABB) -> float:
    """3D IoU of two axis-aligned boxes (0 when both are degenerate)."""
    return float(box_iou_matrix(a.min, a.max, b.min, b.max)[0, 0])


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------
#: ``Frame.meta`` key: the pose is a known teleport (see :class:`Frame`).
TELEPORTED = "teleported"


@dataclass
class Frame:
    """One posed RGB-D observation.

    Attributes:
        rgb: ``[H, W, 3]`` uint8.
        depth: ``[H, W]`` float32 metres, planar z-depth, 0 where invalid.
        K: ``[3, 3]`` float64 intrinsics.
        T_wc: ``[4, 4]`` float64 camera-to-world pose.
        index: keyframe index in its sequence.
        instance: optional ``[H, W]`` int32 ground-truth instance ids (0 = none).
        instance_ids: optional map from instance id to object id (``Type|+x.xx|+y.yy|+z.zz``).
        meta: free-form extras (scene name, stage, timestamps). ``meta[TELEPORTED]`` true: the camera
            was placed at ``T_wc`` (a known, ground-truth pose with no continuity to the last frame,
            e.g. a walkthrough that teleports), so no pose-jump guard applies to it.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_wc: np.ndarray
    index: int = 0
    instance: np.ndarray | None = None
    instance_ids: dict[int, str] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    def validate(self, name: str | None = None) -> Frame:
        """Check shapes, dtypes and finiteness; raise ``ValueError`` naming the frame and the problem."""
        tag = name or f"frame {self.index}"
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"{tag}: rgb must be [H, W, 3] uint8, got {self.rgb.shape} {self.rgb.dtype}")
        H, W = self.rgb.shape[:2]
        if self.depth.shape != (H, W):
            raise ValueError(f"{tag}: depth shape {self.depth.shape} does not match rgb {(H, W)}")
        if not np.issubdtype(self.depth.dtype, np.floating):
            raise ValueError(f"{tag}: depth must be float metres, got dtype {self.depth.dtype}")
        if np.isnan(self.depth).any():
            raise ValueError(f"{tag}: depth contains NaN (use 0 for invalid pixels)")
        if np.asarray(self.K).shape != (3, 3):
            raise ValueError(f"{tag}: K must be 3x3, got {np.asarray(self.K).shape}")
        check_rigid(self.T_wc, name=f"{tag}: T_wc")
        if self.instance is not None and self.instance.shape != (H, W):
            raise ValueError(f"{tag}: instance shape {self.instance.shape} does not match rgb {(H, W)}")
        return self
