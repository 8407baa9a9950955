"""Procedural rooms of the four Dyn-THOR kinds, furnished with catalogue objects, from a seed.

A room is the rectangle ``[0, W] x [0, D]`` (metres, world z up) with walls outside it, a floor
at ``z = 0``, a ceiling, and a door gap in one wall. Furniture stands with its back against the
walls (front towards the room) or in the middle with walking space around it; 15-40 small
objects rest on receptacle surfaces, some inside open shelves and cabinets.

The same ``(kind, seed)`` always yields the same :class:`Scene`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsg_env.geometry import AABB
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.meshes import (
    TEX_PLASTER,
    TEX_TILES,
    TEX_WOOD,
    Mesh,
    Surface,
    box,
    build,
)

__all__ = ["DOOR_H", "DOOR_W", "find_resting_pose", "format_object_id", "generate", "place_small",
           "sample_small_size", "Scene", "SceneObject", "surface_candidates", "WALL_T", "yaw_matrix"]

WALL_T = 0.1
DOOR_W = 1.0
DOOR_H = 2.1


def format_object_id(object_type: str, unity_xyz) -> str:
    """AI2-THOR object id ``Type|+x.xx|+y.yy|+z.zz`` from a Unity position."""
    x, y, z = (float(v) for v in unity_xyz)
    return f"{object_type}|{x:+06.2f}|{y:+06.2f}|{z:+06.2f}"


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    a = np.deg2rad(yaw_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class SceneObject:
    """One object of a built-in scene (mutable: relocation changes its pose and parent).

    Attributes:
        object_id: AI2-THOR id from the initial position (Unity coordinates), stable when moved.
        object_type: catalogue type (or Floor / Wall / Ceiling).
        instance_id: id in the instance image (>= 1).
        mesh: local mesh (bottom centre at the origin, front = local +y).
        surfaces: support surfaces in the local frame (receptacles).
        size: ``[3]`` nominal size (x, y, z) metres.
        color: ``[3]`` base colour.
        pos: ``[3]`` world position of the local origin (bottom centre).
        yaw: heading in degrees about world +z.
        parent: id of the receptacle it rests on or in (None for furniture on the floor).
        parent_inside: whether it rests inside (a compartment) rather than on top.
        category: "structural", "furniture" or "small".
        enabled: False once removed (DisableObject).
    """

    object_id: str
    object_type: str
    instance_id: int
    mesh: Mesh
    surfaces: list[Surface]
    size: np.ndarray
    color: np.ndarray
    pos: np.ndarray
    yaw: float
    parent: str | None = None
    parent_inside: bool = False
    category: str = "small"
    enabled: bool = True
    _cache: dict = field(default_factory=dict, repr=False)

    def set_pose(self, pos, yaw: float) -> None:
        self.pos = np.asarray(pos, dtype=np.float64).copy()
        self.yaw = float(yaw) % 360.0
        self._cache.clear()

    def world_vertices(self) -> np.ndarray:
        """``[V, 3]`` mesh vertices in the world frame."""
        if "v" not in self._cache:
            self._cache["v"] = self.mesh.vertices @ yaw_matrix(self.yaw).T + self.pos
        return self._cache["v"]

    def aabb(self) -> AABB:
        """The world box of the mesh, kept until the next ``set_pose`` (scene generation asks for every other
        object's box per placement try: recomputing them was 0.2 s of a 1.5 s env reset)."""
        if "aabb" not in self._cache:
            v = self.world_vertices()
            self._cache["aabb"] = AABB(v.min(axis=0), v.max(axis=0))
        return self._cache["aabb"]

    def center(self) -> np.ndarray:
        """World position of the centre of the local bounding box (the reported ``position``)."""
        lo, hi = self.mesh.bounds()
        return yaw_matrix(self.yaw) @ ((lo + hi) / 2) + self.pos

    def world_surfaces(self) -> list[tuple[np.ndarray, np.ndarray, float, float, bool]]:
        """Surfaces in the world frame: ``(min_xy [2], max_xy [2], z, clearance, inside)``."""
        out = []
        R = yaw_matrix(self.yaw)
        for s in self.surfaces:
            c = np.array([[s.x0, s.y0, 0], [s.x1, s.y0, 0], [s.x1, s.y1, 0], [s.x0, s.y1, 0]]) @ R.T + self.pos
            out.append((c[:, :2].min(0), c[:, :2].max(0), float(self.pos[2] + s.z), s.clearance, s.inside))
        return out

    @property
    def spec(self) -> cat.ObjectSpec | None:
        return cat.CATALOGUE.get(self.object_type)


@dataclass
class Scene:
    """A furnished room.

    Attributes:
        kind: one of :data:`catalogue.ROOM_KINDS`.
        seed: generation seed.
        width, depth, height: interior extent in x, y and ceiling height (metres).
        door: ``(wall index, start, end)`` of the door gap along that wall (walls: 0 = y=0, 1 = x=W,
            2 = y=D, 3 = x=0).
        objects: all objects, structural first; ``by_id`` indexes them.
        start: ``[2]`` suggested agent start (x, y).
    """

    kind: str
    seed: int
    width: float
    depth: float
    height: float
    door: tuple[int, float, float]
    objects: list[SceneObject] = field(default_factory=list)
    start: np.ndarray = field(default_factory=lambda: np.zeros(2))
    version: int = 0  # bumped on every change of the object set or poses

    @property
    def by_id(self) -> dict[str, SceneObject]:
        return {o.object_id: o for o in self.objects}

    def get(self, object_id: str) -> SceneObject:
        for o in self.objects:
            if o.object_id == object_id:
                return o
        raise KeyError(f"Object ID {object_id} appears to be invalid (not in this scene)")

    def layout_state(self) -> dict:
        """Poses and supports of the small (movable) objects, to undo a relocation with :meth:`apply_layout`."""
        return {o.object_id: (o.pos.copy(), o.yaw, o.parent, o.parent_inside) for o in self.objects
                if o.category == "small"}

    def apply_layout(self, state: dict) -> None:
        """Put the objects of a :meth:`layout_state` back where it recorded them."""
        for oid, (pos, yaw, parent, inside) in state.items():
            o = self.get(oid)
            o.set_pose(pos, yaw)
            o.parent, o.parent_inside = parent, inside
        self.version += 1

    def next_instance_id(self) -> int:
        return 1 + max((o.instance_id for o in self.objects), default=0)

    def bounds(self) -> AABB:
        """World box of all geometry (walls, door frame, floor and ceiling slabs included)."""
        boxes = [o.aabb() for o in self.objects if o.enabled]
        lo = np.min([b.min for b in boxes], axis=0)
        hi = np.max([b.max for b in boxes], axis=0)
        return AABB(lo, hi)

    def new_object_id(self, object_type: str, center_world) -> str:
        """A unique AI2-THOR id for an object whose position is ``center_world``."""
        c = np.asarray(center_world, dtype=np.float64)
        taken = {o.object_id for o in self.objects}
        oid = format_object_id(object_type, (c[0], c[2], c[1]))
        k = 0
        while oid in taken:  # two objects at the same rounded position: nudge the printed x
            k += 1
            oid = format_object_id(object_type, (c[0] + 0.01 * k, c[2], c[1]))
        return oid


# ---------------------------------------------------------------------------------------------
# Generation
# ---------------------------------------------------------------------------------------------
_ROOM_SIZE = {"kitchen": ((4.6, 6.0), (4.2, 5.4)), "living_room": ((5.0, 6.5), (4.6, 6.0)),
              "bedroom": ((4.2, 5.5), (4.0, 5.0)), "bathroom": ((3.2, 3.9), (3.0, 3.6))}
_WALL_COLORS = {"kitchen": ("f1ede4", "e6e9e0", "f3e9d2"), "living_room": ("e9dfcf", "d7dfe6", "efe7da", "dfe4d3"),
                "bedroom": ("dfe6ee", "eee1de", "e6ead9"), "bathroom": ("e4eef2", "f0f0ea")}
_FLOOR = {"kitchen": (TEX_TILES, ("d8d2c6", "b9b2a6", "8c8a86")), "living_room": (TEX_WOOD, ("a9825a", "8e6a45", "c29a6b")),
          "bedroom": (TEX_WOOD, ("b08a62", "9c7650", "c8a57a")), "bathroom": (TEX_TILES, ("e8e8e4", "c9d3d8", "b8b8b8"))}
_N_SMALL = {"kitchen": (22, 32), "living_room": (18, 28), "bedroom": (18, 26), "bathroom": (15, 20)}


def _hex(h: str) -> np.ndarray:
    return np.array([int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4)])


class _Builder:
    def __init__(self, kind: str, seed: int):
        if kind not in cat.ROOM_KINDS:
            raise ValueError(f"unknown room kind {kind!r}; expected one of {cat.ROOM_KINDS}")
        self.rng = np.random.default_rng([int(seed), cat.ROOM_KINDS.index(kind)])
        rng = self.rng
        (w0, w1), (d0, d1) = _ROOM_SIZE[kind]
        # quantise to the 0.25 m grid so the walls line up with reachable positions
        W = round(float(rng.uniform(w0, w1)) * 4) / 4
        D = round(float(rng.uniform(d0, d1)) * 4) / 4
        H = float(np.round(rng.uniform(2.6, 2.9), 2))
        door_wall = int(rng.integers(4))
        L = W if door_wall in (0, 2) else D
        s0 = float(np.round(rng.uniform(0.4, L - 0.4 - DOOR_W), 2))
        self.scene = Scene(kind, int(seed), W, D, H, (door_wall, s0, s0 + DOOR_W))
        self.kind = kind
        # free intervals along each wall (start, end) in wall coordinates
        self.free: list[list[tuple[float, float]]] = []
        for w in range(4):
            Lw = W if w in (0, 2) else D
            iv = [(0.0, Lw)]
            if w == door_wall:  # keep the door and a passage in front of it free
                iv = [(0.0, s0 - 0.15), (s0 + DOOR_W + 0.15, Lw)]
            self.free.append(iv)
        self.footprints: list[tuple[np.ndarray, np.ndarray]] = []  # furniture (min_xy, max_xy)

    # -- objects ----------------------------------------------------------------------------
    def add(self, object_type: str, size, color, pos, yaw, category, parent=None, inside=False,
            mesh_surfaces=None) -> SceneObject:
        sc = self.scene
        if mesh_surfaces is None:
            mesh, surfaces = build(object_type, size, color)
        else:
            mesh, surfaces = mesh_surfaces
        o = SceneObject("", object_type, sc.next_instance_id(), mesh, surfaces, np.asarray(size, float),
                        np.asarray(color, float), np.asarray(pos, float), float(yaw) % 360.0, parent, inside,
                        category)
        o.object_id = sc.new_object_id(object_type, o.center())
        sc.objects.append(o)
        return o

    def structure(self):
        sc, rng = self.scene, self.rng
        W, D, H = sc.width, sc.depth, sc.height
        ftex, fcols = _FLOOR[self.kind]
        fcol = _hex(fcols[int(rng.integers(len(fcols)))])
        wcol = _hex(_WALL_COLORS[self.kind][int(rng.integers(len(_WALL_COLORS[self.kind])))])
        m = Mesh().add(*box((W / 2, D / 2, -0.025), (W + 2 * WALL_T, D + 2 * WALL_T, 0.05)), fcol, ftex)
        m.vertices -= [W / 2, D / 2, -0.05]  # local origin at the bottom centre
        self.add("Floor", (W, D, 0.05), fcol, (W / 2, D / 2, -0.05), 0, "structural", mesh_surfaces=(m, []))
        c = Mesh().add(*box((0, 0, 0.025), (W + 2 * WALL_T, D + 2 * WALL_T, 0.05)), (0.97, 0.97, 0.96), TEX_PLASTER)
        self.add("Ceiling", (W, D, 0.05), (0.97, 0.97, 0.96), (W / 2, D / 2, H), 0, "structural",
                 mesh_surfaces=(c, []))
        wtex = TEX_TILES if self.kind == "bathroom" else TEX_PLASTER
        door_wall, s0, s1 = sc.door
        for w in range(4):
            Lw = W if w in (0, 2) else D
            segs = [(0.0 - WALL_T, Lw + WALL_T, 0.0, H)]
            if w == door_wall:
                segs = [(-WALL_T, s0, 0.0, H), (s1, Lw + WALL_T, 0.0, H), (s0, s1, DOOR_H, H)]
            m = Mesh()
            for a, b, z0, z1 in segs:
                along, mid = b - a, (a + b) / 2
                if w in (0, 2):
                    y = -WALL_T / 2 if w == 0 else D + WALL_T / 2
                    m.add(*box((mid, y, (z0 + z1) / 2), (along, WALL_T, z1 - z0)), wcol, wtex)
                else:
                    x = W + WALL_T / 2 if w == 1 else -WALL_T / 2
                    m.add(*box((x, mid, (z0 + z1) / 2), (WALL_T, along, z1 - z0)), wcol, wtex)
            if w == door_wall:  # door frame
                fc = (0.92, 0.9, 0.86)
                for sa in (s0, s1):
                    p = self.wall_point(w, sa, 0.0)
                    sz = (0.06, WALL_T + 0.04, DOOR_H) if w in (0, 2) else (WALL_T + 0.04, 0.06, DOOR_H)
                    q = p + self.wall_normal(w) * (-WALL_T / 2)
                    m.add(*box((q[0], q[1], DOOR_H / 2), sz), fc, TEX_WOOD)
            lo, hi = m.bounds()
            base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
            m.vertices -= base
            self.add("Wall", (hi - lo), wcol, base, 0, "structural", mesh_surfaces=(m, []))

    # -- wall geometry ------------------------------------------------------------------------
    def wall_point(self, w: int, s: float, off: float) -> np.ndarray:
        """World xy of wall coordinate ``s`` at distance ``off`` into the room."""
        W, D = self.scene.width, self.scene.depth
        return {0: np.array([s, off]), 1: np.array([W - off, s]), 2: np.array([W - s, D - off]),
                3: np.array([off, D - s])}[w]

    @staticmethod
    def wall_normal(w: int) -> np.ndarray:
        return {0: np.array([0.0, 1.0]), 1: np.array([-1.0, 0.0]), 2: np.array([0.0, -1.0]),
                3: np.array([1.0, 0.0])}[w]

    @staticmethod
    def wall_yaw(w: int) -> float:
        # local front (+y) must point along the wall's inward normal
        return {0: 0.0, 1: 90.0, 2: 180.0, 3: 270.0}[w]

    def take_wall(self, width: float, walls=None, at: str = "any", gap: float = 0.02):
        """Reserve ``width`` metres along a wall; returns ``(wall, s_center)`` or None."""
        walls = list(range(4)) if walls is None else list(walls)
        order = [walls[i] for i in self.rng.permutation(len(walls))]
        for w in order:
            cands = [(k, a, b) for k, (a, b) in enumerate(self.free[w]) if b - a >= width + 2 * gap]
            if not cands:
                continue
            k, a, b = cands[int(self.rng.integers(len(cands)))]
            if at == "start":
                s = a + gap
            elif at == "end":
                s = b - gap - width
            else:
                s = float(self.rng.uniform(a + gap, b - gap - width))
            iv = self.free[w]
            iv[k:k + 1] = [x for x in ((a, s - gap), (s + width + gap, b)) if x[1] - x[0] > 0.05]
            return w, s + width / 2
        return None

    def place_wall(self, object_type, size=None, walls=None, at="any", color=None, z=0.0, reserve=True):
        spec = cat.FURNITURE[object_type]
        rng = self.rng
        if size is None:
            size = rng.uniform(spec.size_min, spec.size_max)
        size = np.round(np.asarray(size, float), 3)
        if color is None:
            color = spec.colors[int(rng.integers(len(spec.colors)))]
        got = self.take_wall(size[0], walls, at) if reserve else None
        if got is None:
            return None
        w, s = got
        xy = self.wall_point(w, s, size[1] / 2 + 0.01)
        o = self.add(object_type, size, color, (xy[0], xy[1], z), self.wall_yaw(w), "furniture")
        if z < 1.0:
            self.footprints.append(self._fp(o))
        return o

    def place_after(self, anchor: SceneObject, object_type, size, color=None, side=1, z=0.0, gap=0.0):
        """Place furniture flush beside ``anchor`` along the same wall (used for counter runs)."""
        spec = cat.FURNITURE[object_type]
        if color is None:
            color = spec.colors[int(self.rng.integers(len(spec.colors)))]
        R = yaw_matrix(anchor.yaw)
        along = R[:2, 0] * side
        back_a = anchor.pos[:2] - R[:2, 1] * anchor.size[1] / 2
        c = back_a + along * (anchor.size[0] / 2 + gap + size[0] / 2) + R[:2, 1] * size[1] / 2
        o = self.add(object_type, size, color, (c[0], c[1], z), anchor.yaw, "furniture")
        if z < 1.0:
            self.footprints.append(self._fp(o))
        return o

    @staticmethod
    def _fp(o: SceneObject):
        bb = o.aabb()
        return bb.min[:2], bb.max[:2]

    def free_rect(self, lo, hi, margin: float) -> bool:
        W, D = self.scene.width, self.scene.depth
        if lo[0] < margin or lo[1] < margin or hi[0] > W - margin or hi[1] > D - margin:
            return False
        for a, b in self.footprints:
            if np.all(lo - margin < b) and np.all(hi + margin > a):
                return False
        # keep the door passage free
        dw, s0, s1 = self.scene.door
        p0, p1 = self.wall_point(dw, s0, 0.0), self.wall_point(dw, s1, 1.0)
        dlo, dhi = np.minimum(p0, p1), np.maximum(p0, p1)
        return not (np.all(lo - margin < dhi) and np.all(hi + margin > dlo))

    def place_middle(self, object_type, size=None, margin=0.75, color=None, tries=200, near=None):
        spec = cat.FURNITURE[object_type]
        rng = self.rng
        if size is None:
            size = rng.uniform(spec.size_min, spec.size_max)
        size = np.round(np.asarray(size, float), 3)
        if color is None:
            color = spec.colors[int(rng.integers(len(spec.colors)))]
        W, D = self.scene.width, self.scene.depth
        for _ in range(tries):
            yaw = float(rng.choice([0.0, 90.0]))
            ext = size[:2] if yaw == 0.0 else size[[1, 0]]
            if near is not None:
                c = np.asarray(near, float) + rng.normal(0, 0.3, 2)
            else:
                c = rng.uniform([ext[0] / 2 + margin, ext[1] / 2 + margin],
                                [W - ext[0] / 2 - margin, D - ext[1] / 2 - margin])
            c = np.round(c * 20) / 20
            lo, hi = c - ext / 2, c + ext / 2
            if self.free_rect(lo, hi, margin):
                o = self.add(object_type, size, color, (c[0], c[1], 0.0), yaw, "furniture")
                self.footprints.append(self._fp(o))
                return o
        return None

    def chairs_around(self, table: SceneObject, n: int):
        spec = cat.FURNITURE["Chair"]
        size = np.round(self.rng.uniform(spec.size_min, spec.size_max), 3)
        color = spec.colors[int(self.rng.integers(len(spec.colors)))]
        R = yaw_matrix(table.yaw)
        sides = [(0, 1), (0, -1), (1, 0), (-1, 0)]
        placed = []
        for k in self.rng.permutation(4)[:n]:
            ax, sg = sides[k]
            # offset from the table centre along local x (ax=1) or local y (ax=0)
            half = table.size[0] / 2 if ax == 1 else table.size[1] / 2
            dloc = np.array([sg * (half + 0.12), 0.0]) if ax == 1 else np.array([0.0, sg * (half + 0.12)])
            c = table.pos[:2] + R[:2, :2] @ dloc
            direction = -(R[:2, :2] @ (np.array([sg, 0.0]) if ax == 1 else np.array([0.0, sg])))  # towards table
            yaw = float(np.rad2deg(np.arctan2(direction[1], direction[0])) - 90.0)
            o = self.add("Chair", size, color, (c[0], c[1], 0.0), yaw, "furniture")
            self.footprints.append(self._fp(o))
            placed.append(o)
        return placed

    def on_top(self, base: SceneObject, object_type, size=None, color=None, offset=(0.0, 0.0), yaw_off=0.0):
        """Furniture-like object standing on ``base``'s top surface (a TV on its stand)."""
        spec = cat.FURNITURE[object_type]
        if size is None:
            size = self.rng.uniform(spec.size_min, spec.size_max)
        size = np.round(np.asarray(size, float), 3)
        if color is None:
            color = spec.colors[int(self.rng.integers(len(spec.colors)))]
        top = base.surfaces[0] if not base.surfaces[0].inside else base.surfaces[-1]
        R = yaw_matrix(base.yaw)
        c = base.pos + R @ np.array([offset[0], offset[1], top.z])
        return self.add(object_type, size, color, c, base.yaw + yaw_off, "furniture", parent=base.object_id)

    # -- layouts ------------------------------------------------------------------------------
    def furnish(self):
        getattr(self, f"_furnish_{self.kind}")()

    def _counter_run(self, walls=None, with_sink=True, with_fridge=True, with_stove=True, upper=True):
        rng = self.rng
        cspec = cat.FURNITURE["CounterTop"]
        depth = float(np.round(rng.uniform(0.6, 0.65), 3))
        hgt = float(np.round(rng.uniform(0.9, 0.92), 3))
        ccol = cspec.colors[int(rng.integers(len(cspec.colors)))]
        n1 = float(np.round(rng.uniform(1.0, 1.6), 2))
        n2 = float(np.round(rng.uniform(0.8, 1.3), 2))
        sink_w = float(np.round(rng.uniform(0.6, 0.75), 2))
        fr = cat.FURNITURE["Fridge"]
        fsize = np.round(rng.uniform(fr.size_min, fr.size_max), 3)
        total = n1 + (sink_w + n2 if with_sink else 0.0) + (fsize[0] + 0.02 if with_fridge else 0.0)
        got = self.take_wall(total, walls, at=str(rng.choice(["start", "end", "any"])))
        if got is None:
            return []
        w, s = got
        s0 = s - total / 2
        parts = []
        cur = s0
        fridge_first = bool(rng.integers(2))
        seq = []
        if with_fridge and fridge_first:
            seq.append(("Fridge", fsize))
        seq.append(("CounterTop", np.array([n1, depth, hgt])))
        if with_sink:
            seq.append(("Sink", np.array([sink_w, depth, hgt])))
            seq.append(("CounterTop", np.array([n2, depth, hgt])))
        if with_fridge and not fridge_first:
            seq.append(("Fridge", fsize))
        for t, size in seq:
            size = np.asarray(size, float)
            xy = self.wall_point(w, cur + size[0] / 2, size[1] / 2 + 0.01)
            col = ccol if t in ("CounterTop", "Sink") and t != "Sink" else None
            if col is None:
                sp = cat.FURNITURE[t]
                col = sp.colors[int(rng.integers(len(sp.colors)))]
            o = self.add(t, size, col, (xy[0], xy[1], 0.0), self.wall_yaw(w), "furniture")
            self.footprints.append(self._fp(o))
            parts.append(o)
            cur += size[0] + (0.01 if t == "Fridge" else 0.0)
        counters = [p for p in parts if p.object_type == "CounterTop"]
        if with_stove and counters:
            c = counters[-1]
            for dx in (-0.16, 0.16):
                for dy in (-0.12, 0.12):
                    sz = np.array([0.22, 0.22, 0.03])
                    R = yaw_matrix(c.yaw)
                    off = np.array([c.size[0] / 2 - 0.3 + dx, dy, c.size[2]])
                    self.add("StoveBurner", sz, (0.17, 0.17, 0.18), c.pos + R @ off, c.yaw, "furniture",
                             parent=c.object_id)
        if upper:
            cab = cat.FURNITURE["Cabinet"]
            ccab = cab.colors[int(rng.integers(len(cab.colors)))]
            for c in counters:
                n = max(1, int(c.size[0] // 0.6))
                wcab = c.size[0] / n
                R = yaw_matrix(c.yaw)
                for k in range(n):
                    if rng.random() < 0.25:
                        continue
                    size = np.array([wcab - 0.02, 0.36, 0.72])
                    off = np.array([-c.size[0] / 2 + (k + 0.5) * wcab, -c.size[1] / 2 + 0.18 + 0.01, 0.0])
                    p = c.pos + R @ off
                    p[2] = 1.5
                    self.add("Cabinet", size, ccab, p, c.yaw, "furniture")
        return parts

    def _furnish_kitchen(self):
        rng = self.rng
        self._counter_run()
        if rng.random() < 0.7:
            self.place_wall("Shelf")
        if rng.random() < 0.5:
            self._counter_run(with_sink=False, with_fridge=False, with_stove=False, upper=bool(rng.integers(2)))
        self.place_wall("GarbageCan")
        t = self.place_middle("DiningTable", margin=0.8)
        if t is not None:
            self.chairs_around(t, int(rng.integers(2, 5)))

    def _furnish_living_room(self):
        rng = self.rng
        sofa = self.place_wall("Sofa")
        if sofa is not None:
            w = [k for k in range(4) if self.wall_yaw(k) == sofa.yaw][0]
            opp = (w + 2) % 4
            stand = self.place_wall("TVStand", walls=[opp])
            if stand is not None:
                self.on_top(stand, "Television")
            R = yaw_matrix(sofa.yaw)
            front = sofa.pos[:2] + R[:2, 1] * (sofa.size[1] / 2 + 0.75)
            ct = cat.FURNITURE["CoffeeTable"]
            size = np.round(rng.uniform(ct.size_min, ct.size_max), 3)
            ext = size[:2] if sofa.yaw in (0.0, 180.0) else size[[1, 0]]
            lo, hi = front - ext / 2, front + ext / 2
            if self.free_rect(lo, hi, 0.45):
                o = self.add("CoffeeTable", size, ct.colors[int(rng.integers(len(ct.colors)))],
                             (front[0], front[1], 0.0), sofa.yaw, "furniture")
                self.footprints.append(self._fp(o))
            self.place_wall("SideTable", walls=[w])
        self.place_wall("Shelf")
        if rng.random() < 0.8:
            self.place_wall("ArmChair")
        self.place_wall("FloorLamp")
        if rng.random() < 0.5:
            self.place_wall("Desk")
        if rng.random() < 0.5:
            self.place_wall("Shelf")
        if rng.random() < 0.5:
            self.place_middle("DiningTable", margin=0.8)

    def _furnish_bedroom(self):
        rng = self.rng
        bed = self.place_wall("Bed")
        if bed is not None:
            for side in (-1, 1):
                st = cat.FURNITURE["SideTable"]
                size = np.round(rng.uniform(st.size_min, st.size_max), 3)
                R = yaw_matrix(bed.yaw)
                c = bed.pos[:2] + R[:2, 0] * side * (bed.size[0] / 2 + 0.05 + size[0] / 2) \
                    - R[:2, 1] * (bed.size[1] / 2 - size[1] / 2 - 0.01)
                lo, hi = c - size[:2].max() / 2, c + size[:2].max() / 2
                if self.free_rect(lo, hi, 0.02):
                    o = self.add("SideTable", size, st.colors[int(rng.integers(len(st.colors)))],
                                 (c[0], c[1], 0.0), bed.yaw, "furniture")
                    self.footprints.append(self._fp(o))
        self.place_wall("Dresser")
        desk = self.place_wall("Desk")
        if desk is not None:
            R = yaw_matrix(desk.yaw)
            c = desk.pos[:2] + R[:2, 1] * (desk.size[1] / 2 - 0.05) - R[:2, 0] * 0.2
            sp = cat.FURNITURE["Chair"]
            size = np.round(rng.uniform(sp.size_min, sp.size_max), 3)
            o = self.add("Chair", size, sp.colors[int(rng.integers(len(sp.colors)))], (c[0], c[1], 0.0),
                         desk.yaw + 180.0, "furniture")
            self.footprints.append(self._fp(o))
        self.place_wall("Shelf")
        if rng.random() < 0.5:
            self.place_wall("ArmChair")
        self.place_wall("GarbageCan")

    def _furnish_bathroom(self):
        rng = self.rng
        bt = cat.FURNITURE["Bathtub"]
        size = np.round(rng.uniform(bt.size_min, bt.size_max), 3)
        # the bathtub's long side against the wall: swap so local x is the long side
        tub = self.place_wall("Bathtub", size=(size[1], size[0], size[2]), at=str(rng.choice(["start", "end"])))
        del tub
        runs = self._counter_run(with_fridge=False, with_stove=False, upper=False)
        if runs:
            c = runs[0]
            R = yaw_matrix(c.yaw)
            p = c.pos + R @ np.array([0.0, -c.size[1] / 2 + 0.19, 0.0])
            p[2] = 1.45
            self.add("Cabinet", np.array([min(0.8, c.size[0] - 0.1), 0.36, 0.7]), (0.96, 0.96, 0.95), p, c.yaw,
                     "furniture")
        self.place_wall("Toilet")
        self.place_wall("Shelf", size=(0.7, 0.35, 1.3))
        if rng.random() < 0.6:
            self.place_wall("SideTable")
        self.place_wall("GarbageCan", size=(0.26, 0.26, 0.32))

    # -- small objects ------------------------------------------------------------------------
    def receptacle_surfaces(self):
        out = []
        for o in self.scene.objects:
            if o.category != "furniture" or not o.surfaces:
                continue
            for k, (lo, hi, z, clear, inside) in enumerate(o.world_surfaces()):
                out.append((o, k, lo, hi, z, clear, inside))
        return out

    def populate(self):
        rng = self.rng
        n0, n1 = _N_SMALL[self.kind]
        target = int(rng.integers(n0, n1 + 1))
        surfs = self.receptacle_surfaces()
        types = [t for t, s in cat.SMALL.items() if self.kind in s.rooms]
        present = {o.object_type for o, *_ in surfs}
        types = [t for t in types if any(r in present for r in cat.SMALL[t].receptacles)]
        wts = np.array([cat.SMALL[t].rooms[self.kind] for t in types], float)
        wts /= wts.sum()
        placed = 0
        tries = 0
        while placed < target and tries < target * 30:
            tries += 1
            t = types[int(rng.choice(len(types), p=wts))]
            if place_small(self.scene, t, rng, surfaces=surfs, category="small") is not None:
                placed += 1
        # make sure every room has at least 15 objects (the lower bound)
        while placed < 15 and tries < 4000:
            tries += 1
            t = types[int(rng.integers(len(types)))]
            if place_small(self.scene, t, rng, surfaces=surfs, category="small") is not None:
                placed += 1


def sample_small_size(object_type: str, rng: np.random.Generator) -> np.ndarray:
    sp = cat.SMALL[object_type]
    lo, hi = np.asarray(sp.size_min), np.asarray(sp.size_max)
    return np.round(lo + (hi - lo) * rng.uniform(0, 1), 4)


def surface_candidates(scene: Scene, object_type: str, exclude_parent: str | None = None):
    """All ``(receptacle, k, min_xy, max_xy, z, clearance, inside)`` surfaces ``object_type`` may use."""
    allowed = set(cat.SMALL[object_type].receptacles) if object_type in cat.SMALL else set()
    out = []
    for o in scene.objects:
        if not o.enabled or o.category != "furniture" or o.object_type not in allowed or not o.surfaces:
            continue
        if exclude_parent is not None and o.object_id == exclude_parent:
            continue
        for k, (lo, hi, z, clear, inside) in enumerate(o.world_surfaces()):
            out.append((o, k, lo, hi, z, clear, inside))
    return out


def find_resting_pose(scene: Scene, mesh: Mesh, surface, rng: np.random.Generator, ignore: set[str],
                      tries: int = 20, yaw: float | None = None, margin: float = 0.01):
    """A collision-free resting pose of ``mesh`` on ``surface`` (a ``surface_candidates`` row).

    The mesh's bottom lies on the support plane; its rotated box stays within the surface
    rectangle (or centred on it when the object is larger) and below the clearance, and it does
    not overlap the box of any other enabled object (except its receptacle and ``ignore``).

    Returns:
        ``(pos [3], yaw_deg)`` or None.
    """
    rec, _k, lo, hi, z, clear, _inside = surface
    lo_m, hi_m = mesh.bounds()
    if hi_m[2] - lo_m[2] > clear - 0.005:
        return None
    others = [o.aabb() for o in scene.objects
              if o.enabled and o.category != "structural" and o.object_id != rec.object_id
              and o.object_id not in ignore]
    # the receptacle's own other parts (e.g. a shelf board above) must not be hit either
    omin = np.array([b.min for b in others]) if others else np.zeros((0, 3))
    omax = np.array([b.max for b in others]) if others else np.zeros((0, 3))
    for _ in range(tries):
        y = float(rng.uniform(0, 360)) if yaw is None else float(yaw)
        R = yaw_matrix(y)
        v = mesh.vertices @ R.T
        vlo, vhi = v.min(0), v.max(0)
        half_lo, half_hi = -vlo[:2], vhi[:2]
        cmin = lo + half_lo
        cmax = hi - half_hi
        c = np.empty(2)
        for d in range(2):
            if cmin[d] <= cmax[d]:
                c[d] = rng.uniform(cmin[d], cmax[d])
            else:
                c[d] = (lo[d] + hi[d]) / 2 - (vlo[d] + vhi[d]) / 2
        pos = np.array([c[0], c[1], z - vlo[2]])
        blo, bhi = vlo + pos, vhi + pos
        if len(omin):
            hit = np.all((blo[None] < omax - margin * 0) & (bhi[None] > omin), axis=1)
            if hit.any():
                continue
        return pos, y % 360.0
    return None


def place_small(scene: Scene, object_type: str, rng: np.random.Generator, surfaces=None, category="small",
                size=None, color=None) -> SceneObject | None:
    """Create and place a new small object of ``object_type`` on an allowed surface (or None)."""
    sp = cat.SMALL[object_type]
    if size is None:
        size = sample_small_size(object_type, rng)
    if color is None:
        color = sp.colors[int(rng.integers(len(sp.colors)))]
    mesh, surf = build(object_type, size, color)
    allowed = set(sp.receptacles)
    cands = [s for s in (surfaces if surfaces is not None else surface_candidates(scene, object_type))
             if s[0].object_type in allowed and s[0].enabled]
    if not cands:
        return None
    area = np.array([max(1e-4, float(np.prod(s[3] - s[2]))) for s in cands]) ** 0.5
    for _ in range(4):
        s = cands[int(rng.choice(len(cands), p=area / area.sum()))]
        got = find_resting_pose(scene, mesh, s, rng, ignore=set())
        if got is None:
            continue
        pos, yaw = got
        o = SceneObject("", object_type, scene.next_instance_id(), mesh, surf, np.asarray(size, float),
                        np.asarray(color, float), pos, yaw, s[0].object_id, bool(s[6]), category)
        o.object_id = scene.new_object_id(object_type, o.center())
        scene.objects.append(o)
        scene.version += 1
        return o
    return None


def generate(kind: str, seed: int) -> Scene:
    """A furnished room of ``kind`` from ``seed`` (deterministic).

    Args:
        kind: "kitchen", "living_room", "bedroom" or "bathroom".
        seed: any non-negative integer.

    Returns:
        The :class:`Scene`; ``scene.start`` is left for the simulator to choose.
    """
    if int(seed) < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    b = _Builder(kind, int(seed))
    b.structure()
    b.furnish()
    b.populate()
    return b.scene
