"""Keeping a virtual camera pose valid: in free space, at a sane height, no roll, bounded pitch."""

from __future__ import annotations

import numpy as np

from dsg_env.change.config import OptimalViewConfig
from dsg_env.geometry import yaw_pitch_pose

__all__ = ["is_valid", "project_to_valid"]


def project_to_valid(T_wc: np.ndarray, start: np.ndarray, obstacles: np.ndarray | None, floor_z: float,
                     cfg: OptimalViewConfig) -> np.ndarray:
    """The nearest valid pose to ``T_wc`` (a retraction applied after every optimiser step).

    - roll is removed and the pitch clamped to ``max_pitch_deg`` (the camera's x axis stays horizontal);
    - the height above ``floor_z`` is clamped to ``[min_height, max_height]``;
    - the camera stays within ``max_travel`` of ``start`` and at least ``min_clearance`` from every
      obstacle point (mapped Gaussians: walls, furniture): a camera inside a wall is pushed out.
    """
    fwd = T_wc[:3, 2]
    yaw = np.degrees(np.arctan2(fwd[1], fwd[0]))
    pitch = np.degrees(np.arcsin(np.clip(-fwd[2], -1, 1)))
    pitch = float(np.clip(pitch, -cfg.max_pitch_deg, cfg.max_pitch_deg))
    c = T_wc[:3, 3].copy()
    c[2] = np.clip(c[2], floor_z + cfg.min_height, floor_z + cfg.max_height)
    d = c - start[:3, 3]
    if np.linalg.norm(d) > cfg.max_travel:
        c = start[:3, 3] + d / np.linalg.norm(d) * cfg.max_travel
    if obstacles is not None and len(obstacles):
        for _ in range(3):
            dist = np.linalg.norm(obstacles - c, axis=1)
            near = dist < cfg.min_clearance
            if not near.any():
                break
            push = (c - obstacles[near]) / np.maximum(dist[near, None], 1e-6)
            c = c + push.mean(axis=0) * (cfg.min_clearance - dist[near].min())
    return yaw_pitch_pose(c, yaw, pitch)


def is_valid(T_wc: np.ndarray, obstacles: np.ndarray | None, floor_z: float, cfg: OptimalViewConfig) -> bool:
    h = T_wc[2, 3] - floor_z
    if not (cfg.min_height - 1e-6 <= h <= cfg.max_height + 1e-6):
        return False
    if abs(T_wc[2, 0]) > 1e-6:  # camera x axis must be horizontal (no roll)
        return False
    if obstacles is not None and len(obstacles):
        if np.linalg.norm(obstacles - T_wc[:3, 3], axis=1).min() < cfg.min_clearance * 0.5:
            return False
    return True
