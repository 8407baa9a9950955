"""Coloured point-cloud export (open3d PLY): map points coloured by object, or by object state."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import to_rgb

from dsg_env.io import atomic_path
from dsg_env.viz.common import state_color

__all__ = ["object_colors", "write_object_cloud_ply"]


def object_colors(object_ids: Sequence) -> np.ndarray:
    """Deterministic ``[N, 3]`` float colours in [0.25, 1] per object id (ints or strings; same id, same colour)."""
    ids = list(object_ids)
    uniq = {k: None for k in ids}
    for k in uniq:
        h = hashlib.md5(str(k).encode()).digest()
        uniq[k] = (0.25 + 0.75 * h[0] / 255.0, 0.25 + 0.75 * h[1] / 255.0, 0.25 + 0.75 * h[2] / 255.0)
    return np.array([uniq[k] for k in ids], dtype=np.float64).reshape(len(ids), 3)


def write_object_cloud_ply(
    path: str | os.PathLike,
    points,
    object_ids: Sequence,
    *,
    states: Mapping | None = None,
    colors=None,
    ascii: bool = False,
) -> Path:
    """Write map points as a coloured PLY (open3d), atomically (temp file + rename).

    Args:
        path: target ``.ply`` path; parent folders are created.
        points: ``[N, 3]`` world points.
        object_ids: ``[N]`` object id of each point (int or str).
        states: optional ``{object_id: state}``: colour by change state (stable / appeared /
            missing, as in the figures) instead of by object; ids not in it are grey.
        colors: optional explicit ``[N, 3]`` colours in [0, 1] (overrides ``states``).
        ascii: write ASCII PLY instead of binary.

    Returns:
        The target path.
    """
    import open3d as o3d  # lazy: heavy, and only this helper needs it

    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"write_object_cloud_ply writes PLY: the path must end in .ply, got {str(path)!r}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points has non-finite values")
    ids = list(object_ids)
    if len(ids) != len(p):
        raise ValueError(f"object_ids must have one entry per point: {len(ids)} ids for {len(p)} points")
    if colors is not None:
        c = np.asarray(colors, dtype=np.float64)
        if c.shape != p.shape:
            raise ValueError(f"colors must be [N, 3] = {p.shape}, got {c.shape}")
        if np.any(c < 0) or np.any(c > 1):
            raise ValueError("colors must be in [0, 1]")
    elif states is not None:
        c = np.array([to_rgb(state_color(states.get(k, "?"))) for k in ids], dtype=np.float64).reshape(-1, 3)
    else:
        c = object_colors(ids)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(p)
    pc.colors = o3d.utility.Vector3dVector(c)
    with atomic_path(path, suffix=".ply") as tmp:  # open3d picks the writer by the extension
        if not o3d.io.write_point_cloud(tmp, pc, write_ascii=bool(ascii)):
            raise OSError(f"open3d could not write {path}")
    return path
