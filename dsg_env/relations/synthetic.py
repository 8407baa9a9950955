"""Point clouds of simple shapes and random furnished rooms, for tests and benchmarks of this stage.

Everything is seeded: the same arguments give the same points.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dsg_env.relations.objects import RelationObject

__all__ = ["box_surface_points", "open_box_points", "random_scene", "table_points"]

_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")


def box_surface_points(
    center: Sequence[float],
    size: Sequence[float],
    n: int,
    rng: np.random.Generator | int = 0,
    faces: Sequence[str] = _FACES,
) -> np.ndarray:
    """Points sampled uniformly (by area) on some faces of an axis-aligned box.

    Args:
        center: ``[3]`` box centre (m).
        size: ``[3]`` box size (m, >= 0).
        n: number of points.
        rng: generator or seed.
        faces: which faces to sample, from ``"-x", "+x", "-y", "+y", "-z", "+z"``.

    Returns:
        ``[n, 3]`` float64 points.
    """
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    c, s = np.asarray(center, dtype=np.float64), np.asarray(size, dtype=np.float64)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    bad = [f for f in faces if f not in _FACES]
    if bad or not faces:
        raise ValueError(f"faces must be a non-empty subset of {_FACES}, got {list(faces)}")
    areas = []
    for f in faces:
        ax = "xyz".index(f[1])
        others = [k for k in range(3) if k != ax]
        areas.append(s[others[0]] * s[others[1]])
    areas = np.asarray(areas)
    p = areas / areas.sum() if areas.sum() > 0 else np.full(len(faces), 1.0 / len(faces))
    which = rng.choice(len(faces), size=n, p=p)
    u = rng.random((n, 3)) - 0.5
    pts = c + u * s
    for k, f in enumerate(faces):
        ax = "xyz".index(f[1])
        sel = which == k
        pts[sel, ax] = c[ax] + (0.5 if f[0] == "+" else -0.5) * s[ax]
    return pts


def open_box_points(center, size, n: int, rng: np.random.Generator | int = 0) -> np.ndarray:
    """A container open at the top (a bowl, a basket, a drawer): all faces but ``+z``."""
    return box_surface_points(center, size, n, rng, faces=("-x", "+x", "-y", "+y", "-z"))


def table_points(
    center_xy: Sequence[float],
    size: Sequence[float],
    n: int,
    rng: np.random.Generator | int = 0,
    top_thickness: float = 0.04,
    leg: float = 0.05,
    floor_z: float = 0.0,
) -> np.ndarray:
    """A table standing on the floor: a top slab and four legs, about 75 % of the points on the top.

    Args:
        center_xy: ``[2]`` centre of the table in the floor plane.
        size: ``[3]`` overall size (width x, depth y, height z).
        n: number of points.
        rng: generator or seed.
        top_thickness: slab thickness (m).
        leg: leg side (m).
        floor_z: height of the floor.

    Returns:
        ``[n, 3]`` points; their box spans ``floor_z .. floor_z + size[2]``.
    """
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    sx, sy, sz = (float(v) for v in size)
    cx, cy = (float(v) for v in center_xy)
    n_top = max(1, int(round(0.75 * n)))
    n_leg = n - n_top
    top = box_surface_points((cx, cy, floor_z + sz - top_thickness / 2), (sx, sy, top_thickness), n_top, rng)
    legs = []
    h = sz - top_thickness
    for k, (dx, dy) in enumerate([(-1, -1), (1, -1), (-1, 1), (1, 1)]):
        m = n_leg // 4 + (1 if k < n_leg % 4 else 0)
        if m == 0:
            continue
        c = (cx + dx * (sx / 2 - leg / 2), cy + dy * (sy / 2 - leg / 2), floor_z + h / 2)
        legs.append(box_surface_points(c, (leg, leg, h), m, rng, faces=("-x", "+x", "-y", "+y", "-z")))
    return np.concatenate([top, *legs]) if legs else top


_SMALL_TYPES = ("Mug", "Apple", "Book", "Bowl", "Vase", "CellPhone", "Laptop", "Plate", "Pen", "Candle")


def random_scene(
    n_objects: int, points_per_object: int = 500, seed: int = 0, room_size: float | None = None
) -> list[RelationObject]:
    """A random furnished room: tables on the floor with small objects on them, and some on the floor.

    About one object in six is a table (1.0-1.6 m wide, 0.75 m high); the others rest on a random
    table's top at random positions (they may touch each other) or stand on the floor. The room
    grows with the object count so the density of furniture stays about the same.

    Args:
        n_objects: total number of objects (>= 1).
        points_per_object: points per object (box surfaces).
        seed: everything is drawn from it.
        room_size: side of the square room (m); default ``1.5 * sqrt(n_objects)``.

    Returns:
        The objects, ids ``Type|+x.xx|+y.yy|+z.zz`` of their centres.
    """
    if n_objects < 1:
        raise ValueError(f"n_objects must be >= 1, got {n_objects}")
    rng = np.random.default_rng(seed)
    side = float(room_size) if room_size is not None else 1.5 * np.sqrt(n_objects)
    n_tables = max(1, n_objects // 6)
    tables = []
    objs: list[RelationObject] = []

    def add(label: str, pts: np.ndarray):
        c = (pts.min(0) + pts.max(0)) / 2
        oid = f"{label}|{c[0]:+.2f}|{c[1]:+.2f}|{c[2]:+.2f}|{len(objs)}"
        objs.append(RelationObject.from_points(oid, label, pts))

    for _ in range(min(n_tables, n_objects)):
        size = (rng.uniform(1.0, 1.6), rng.uniform(0.6, 0.9), 0.75)
        xy = rng.uniform(size[0] / 2, side - size[0] / 2), rng.uniform(size[1] / 2, side - size[1] / 2)
        tables.append((xy, size))
        add("DiningTable", table_points(xy, size, points_per_object, rng))
    while len(objs) < n_objects:
        label = _SMALL_TYPES[int(rng.integers(len(_SMALL_TYPES)))]
        s = rng.uniform(0.06, 0.3, size=3)
        if rng.random() < 0.8:
            (tx, ty), (sx, sy, sz) = tables[int(rng.integers(len(tables)))]
            c = (tx + rng.uniform(-0.45, 0.45) * sx, ty + rng.uniform(-0.45, 0.45) * sy, sz + s[2] / 2)
        else:
            c = (rng.uniform(0.2, side - 0.2), rng.uniform(0.2, side - 0.2), s[2] / 2)
        add(label, box_surface_points(c, s, points_per_object, rng))
    return objs
