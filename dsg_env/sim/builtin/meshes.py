"""Triangle meshes composed from primitives (boxes, cylinders, frusta, spheres, tori).

Every mesh lives in its object's local frame: metres, z up, the origin at the centre of the
footprint on the floor (``z = 0`` is the bottom), the *front* facing local ``+y``. A mesh carries
per-triangle material attributes (base colour and texture kind) so the renderer can shade without
per-pixel branching.

The builders in :data:`BUILDERS` turn an object type and a size ``(sx, sy, sz)`` into a
:class:`Mesh` and, for receptacles, a list of :class:`Surface` rectangles objects can rest on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["box", "build", "build_alarm_clock", "build_apple", "build_armchair", "build_bathtub", "build_bed",
           "build_book", "build_bottle", "build_bowl", "build_box", "build_bread", "build_cabinet",
           "build_candle", "build_cd", "build_cellphone", "build_chair", "build_coffee_table",
           "build_countertop", "build_cup", "build_desk", "build_dining_table", "build_dresser", "build_flat",
           "build_floor_lamp", "build_fridge", "build_garbage_can", "build_kettle", "build_keychain",
           "build_knife", "build_laptop", "build_mug", "build_pan", "build_pen", "build_pillow", "build_plate",
           "build_pot", "build_potted_plant", "build_remote", "build_shelf", "build_side_table", "build_sink",
           "build_soap_bar", "build_soap_bottle", "build_sofa", "build_spray_bottle", "build_statue",
           "build_stove_burner", "build_table", "build_teddy", "build_television", "build_toilet",
           "build_toilet_paper", "build_tomato", "build_towel", "build_tvstand", "build_vase", "build_watch",
           "BUILDERS", "cylinder", "frustum", "Mesh", "sphere", "Surface", "TEX_FABRIC", "TEX_METAL",
           "TEX_NOISE", "TEX_PAPER", "TEX_PLAIN", "TEX_PLASTER", "TEX_SCALE", "TEX_SCREEN", "TEX_TILES",
           "TEX_WOOD", "TEXTURE_NAMES", "torus_arc"]

# Texture kinds understood by the renderer (index into its texture tables).
TEX_PLAIN, TEX_WOOD, TEX_FABRIC, TEX_TILES, TEX_NOISE, TEX_METAL, TEX_PAPER, TEX_SCREEN, TEX_PLASTER = range(9)
TEXTURE_NAMES = ("plain", "wood", "fabric", "tiles", "noise", "metal", "paper", "screen", "plaster")
# Texture repetitions per metre (the renderer's tables are one period).
TEX_SCALE = {TEX_PLAIN: 2.0, TEX_WOOD: 0.8, TEX_FABRIC: 6.0, TEX_TILES: 1.5, TEX_NOISE: 4.0,
             TEX_METAL: 3.0, TEX_PAPER: 20.0, TEX_SCREEN: 1.0, TEX_PLASTER: 1.5}


@dataclass
class Mesh:
    """Triangle soup with per-triangle material.

    Attributes:
        vertices: ``[V, 3]`` float64 local coordinates.
        triangles: ``[F, 3]`` int64 vertex indices (counter-clockwise seen from outside).
        colors: ``[F, 3]`` float32 base colour in [0, 1].
        textures: ``[F]`` int8 texture kind (``TEX_*``).
    """

    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int64))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float32))
    textures: np.ndarray = field(default_factory=lambda: np.zeros((0,), dtype=np.int8))

    def add(self, verts: np.ndarray, tris: np.ndarray, color, texture: int = TEX_PLAIN) -> Mesh:
        off = len(self.vertices)
        self.vertices = np.concatenate([self.vertices, np.asarray(verts, dtype=np.float64)])
        self.triangles = np.concatenate([self.triangles, np.asarray(tris, dtype=np.int64) + off])
        n = len(tris)
        self.colors = np.concatenate([self.colors, np.tile(np.asarray(color, np.float32)[None], (n, 1))])
        self.textures = np.concatenate([self.textures, np.full(n, texture, dtype=np.int8)])
        return self

    def extend(self, other: Mesh) -> Mesh:
        off = len(self.vertices)
        self.vertices = np.concatenate([self.vertices, other.vertices])
        self.triangles = np.concatenate([self.triangles, other.triangles + off])
        self.colors = np.concatenate([self.colors, other.colors])
        self.textures = np.concatenate([self.textures, other.textures])
        return self

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


@dataclass(frozen=True)
class Surface:
    """A horizontal rectangle in an object's local frame that other objects can rest on.

    Attributes:
        x0, x1, y0, y1: extent in local x and y (metres).
        z: height of the support plane above the object's bottom.
        clearance: free height above the plane (``inf`` for open tops).
        inside: True for a compartment (shelf level, cabinet, basin): objects there are ``in`` it.
    """

    x0: float
    x1: float
    y0: float
    y1: float
    z: float
    clearance: float = float("inf")
    inside: bool = False


# ---------------------------------------------------------------------------------------------
# Primitives (return vertices, triangles)
# ---------------------------------------------------------------------------------------------
_BOX_TRIS = np.array([
    [0, 2, 1], [0, 3, 2],  # bottom (z-)
    [4, 5, 6], [4, 6, 7],  # top (z+)
    [0, 1, 5], [0, 5, 4],  # y-
    [2, 3, 7], [2, 7, 6],  # y+
    [1, 2, 6], [1, 6, 5],  # x+
    [3, 0, 4], [3, 4, 7],  # x-
], dtype=np.int64)


def box(center, size):
    """Axis-aligned box: 8 vertices, 12 triangles."""
    c, s = np.asarray(center, float), np.asarray(size, float) / 2
    v = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                  [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float) * s + c
    return v, _BOX_TRIS.copy()


def frustum(base_center, r_bottom: float, r_top: float, height: float, seg: int = 12, axis: int = 2,
            caps: bool = True):
    """Cylinder / truncated cone along ``axis`` from ``base_center``; a cone when ``r_top == 0``."""
    a = np.linspace(0, 2 * np.pi, seg, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    bot = np.zeros((seg, 3))
    top = np.zeros((seg, 3))
    others = [i for i in range(3) if i != axis]
    bot[:, others[0]], bot[:, others[1]] = ring[:, 0] * r_bottom, ring[:, 1] * r_bottom
    top[:, others[0]], top[:, others[1]] = ring[:, 0] * r_top, ring[:, 1] * r_top
    top[:, axis] = height
    c0 = np.zeros(3)
    c1 = np.zeros(3)
    c1[axis] = height
    v = np.concatenate([bot, top, c0[None], c1[None]]) + np.asarray(base_center, float)
    i = np.arange(seg)
    j = (i + 1) % seg
    tris = [np.stack([i, j, seg + j], 1), np.stack([i, seg + j, seg + i], 1)]
    if caps:
        tris += [np.stack([np.full(seg, 2 * seg), j, i], 1), np.stack([np.full(seg, 2 * seg + 1), seg + i, seg + j], 1)]
    return v, np.concatenate(tris)


def cylinder(base_center, radius: float, height: float, seg: int = 12, axis: int = 2):
    return frustum(base_center, radius, radius, height, seg, axis)


def sphere(center, radius, n_lat: int = 6, n_lon: int = 10, squash=(1.0, 1.0, 1.0)):
    """UV sphere (optionally scaled per axis by ``squash``)."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    pts = np.stack([np.sin(la) * np.cos(lo), np.sin(la) * np.sin(lo), np.cos(la)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], pts, [[0, 0, -1]]]) * radius * np.asarray(squash) + np.asarray(center, float)
    tris = []
    nl = n_lon
    for k in range(nl):  # top fan
        tris.append([0, 1 + k, 1 + (k + 1) % nl])
    for r in range(n_lat - 2):
        for k in range(nl):
            a, b = 1 + r * nl + k, 1 + r * nl + (k + 1) % nl
            c, d = a + nl, b + nl
            tris += [[a, c, d], [a, d, b]]
    last = len(v) - 1
    base = 1 + (n_lat - 2) * nl
    for k in range(nl):
        tris.append([last, base + (k + 1) % nl, base + k])
    return v, np.asarray(tris, dtype=np.int64)


def torus_arc(center, R: float, r: float, a0: float, a1: float, seg: int = 8, tube: int = 6, plane: str = "xz"):
    """Part of a torus (a handle): major radius ``R`` swept from angle a0 to a1 in ``plane``."""
    t = np.linspace(a0, a1, seg + 1)
    p = np.linspace(0, 2 * np.pi, tube, endpoint=False)
    T, P = np.meshgrid(t, p, indexing="ij")
    rad = R + r * np.cos(P)
    u, w, out = rad * np.cos(T), rad * np.sin(T), r * np.sin(P)
    if plane == "xz":
        pts = np.stack([u, out, w], -1)
    else:  # "yz"
        pts = np.stack([out, u, w], -1)
    v = pts.reshape(-1, 3) + np.asarray(center, float)
    tris = []
    for i in range(seg):
        for k in range(tube):
            a, b = i * tube + k, i * tube + (k + 1) % tube
            c, d = a + tube, b + tube
            tris += [[a, c, d], [a, d, b]]
    return v, np.asarray(tris, dtype=np.int64)


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
def _shade(c, f: float):
    return np.clip(np.asarray(c, float) * f, 0, 1)


def _legs(m: Mesh, sx, sy, h, t, color, tex=TEX_WOOD, inset=0.03, round_legs=False):
    for dx in (-1, 1):
        for dy in (-1, 1):
            x, y = dx * (sx / 2 - inset - t / 2), dy * (sy / 2 - inset - t / 2)
            if round_legs:
                m.add(*cylinder((x, y, 0), t / 2, h, seg=8), color, tex)
            else:
                m.add(*box((x, y, h / 2), (t, t, h)), color, tex)


def _shelf_unit(m: Mesh, sx, sy, sz, n_levels, color, tex, back=True):
    """Open box frame with ``n_levels`` inner boards; returns the inner surfaces."""
    t = 0.025
    m.add(*box((-sx / 2 + t / 2, 0, sz / 2), (t, sy, sz)), color, tex)
    m.add(*box((sx / 2 - t / 2, 0, sz / 2), (t, sy, sz)), color, tex)
    m.add(*box((0, 0, sz - t / 2), (sx, sy, t)), color, tex)
    m.add(*box((0, 0, 0.04), (sx - 2 * t, sy, 0.08)), _shade(color, 0.8), tex)
    if back:
        m.add(*box((0, -sy / 2 + 0.01, sz / 2), (sx - 2 * t, 0.02, sz)), _shade(color, 0.85), tex)
    surfaces = []
    levels = np.linspace(0.08, sz - t, n_levels + 1)
    for k, z in enumerate(levels[:-1]):
        if k > 0:
            m.add(*box((0, 0, z - t / 2), (sx - 2 * t, sy - 0.02, t)), color, tex)
        clear = levels[k + 1] - z - (t if k + 1 < n_levels else 0.0) - 0.01
        surfaces.append(Surface(-sx / 2 + t + 0.02, sx / 2 - t - 0.02, -sy / 2 + 0.04, sy / 2 - 0.02, float(z),
                                clearance=float(clear), inside=True))
    surfaces.append(Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, float(sz)))
    return surfaces


# ---------------------------------------------------------------------------------------------
# Furniture and receptacles
# ---------------------------------------------------------------------------------------------
def build_countertop(s, col):
    sx, sy, sz = s
    m = Mesh()
    top = 0.04
    m.add(*box((0, 0, sz - top / 2), (sx, sy, top)), col, TEX_NOISE)
    body = (0.95, 0.93, 0.88)
    m.add(*box((0, -0.03, (sz - top) / 2), (sx - 0.02, sy - 0.06, sz - top)), body, TEX_PLAIN)
    m.add(*box((0, sy / 2 - 0.06, 0.05), (sx - 0.02, 0.02, 0.1)), (0.15, 0.15, 0.15), TEX_PLAIN)  # plinth
    n_doors = max(1, int(round(sx / 0.6)))
    w = sx / n_doors
    for k in range(n_doors):
        x = -sx / 2 + (k + 0.5) * w
        m.add(*box((x, sy / 2 - 0.025, 0.5), (w - 0.03, 0.02, 0.72)), _shade(body, 0.93), TEX_PLAIN)
        m.add(*box((x + w / 2 - 0.08, sy / 2 - 0.005, 0.7), (0.02, 0.02, 0.14)), (0.6, 0.6, 0.62), TEX_METAL)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_cabinet(s, col):
    """Wall (upper) cabinet: open-front compartment with one inner board (objects go in)."""
    sx, sy, sz = s
    m = Mesh()
    surf = _shelf_unit(m, sx, sy, sz, 2, col, TEX_WOOD)
    surf = surf[:-1]  # its top is too high to use
    # one door half open on the left half, so the cabinet reads as a cabinet
    m.add(*box((-sx / 4, sy / 2 - 0.01, sz / 2), (sx / 2 - 0.01, 0.02, sz - 0.04)), _shade(col, 0.92), TEX_WOOD)
    m.add(*box((-0.04, sy / 2 + 0.005, sz * 0.25), (0.02, 0.02, 0.12)), (0.6, 0.6, 0.62), TEX_METAL)
    half = [Surface(0.0, su.x1, su.y0, su.y1, su.z, su.clearance, True) for su in surf]
    return m, half


def build_fridge(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, TEX_METAL)
    m.add(*box((0, sy / 2 + 0.003, sz * 0.62), (sx - 0.02, 0.006, 0.01)), _shade(col, 0.6), TEX_PLAIN)
    for z0, z1 in ((0.75 * sz, 0.95 * sz), (0.35 * sz, 0.58 * sz)):
        m.add(*box((sx / 2 - 0.07, sy / 2 + 0.03, (z0 + z1) / 2), (0.03, 0.03, z1 - z0)), (0.8, 0.8, 0.82), TEX_METAL)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_table(s, col, tex=TEX_WOOD, round_legs=False):
    sx, sy, sz = s
    m = Mesh()
    t = 0.04
    m.add(*box((0, 0, sz - t / 2), (sx, sy, t)), col, tex)
    m.add(*box((0, 0, sz - t - 0.04), (sx - 0.12, sy - 0.12, 0.08)), _shade(col, 0.85), tex)
    _legs(m, sx, sy, sz - t, 0.06, _shade(col, 0.8), tex, inset=0.04, round_legs=round_legs)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_dining_table(s, col):
    return build_table(s, col)


def build_coffee_table(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz - 0.025), (sx, sy, 0.05)), col, TEX_WOOD)
    m.add(*box((0, 0, 0.08), (sx - 0.1, sy - 0.1, 0.025)), _shade(col, 0.8), TEX_WOOD)
    _legs(m, sx, sy, sz - 0.05, 0.05, _shade(col, 0.7), TEX_WOOD, inset=0.03)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_side_table(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz - 0.02), (sx, sy, 0.04)), col, TEX_WOOD)
    m.add(*box((0, 0, sz - 0.14), (sx - 0.04, sy - 0.04, 0.2)), _shade(col, 0.9), TEX_WOOD)
    m.add(*box((0, sy / 2 - 0.02, sz - 0.14), (0.08, 0.02, 0.025)), (0.7, 0.65, 0.4), TEX_METAL)
    _legs(m, sx, sy, sz - 0.2, 0.04, _shade(col, 0.75), TEX_WOOD, inset=0.02)
    return m, [Surface(-sx / 2 + 0.02, sx / 2 - 0.02, -sy / 2 + 0.02, sy / 2 - 0.02, sz)]


def build_desk(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz - 0.02), (sx, sy, 0.04)), col, TEX_WOOD)
    m.add(*box((sx / 2 - 0.22, 0, (sz - 0.04) / 2), (0.42, sy - 0.04, sz - 0.04)), _shade(col, 0.9), TEX_WOOD)
    for z in (0.2, 0.45, 0.62):
        m.add(*box((sx / 2 - 0.22, sy / 2 - 0.01, z), (0.36, 0.02, 0.16)), _shade(col, 0.8), TEX_WOOD)
        m.add(*box((sx / 2 - 0.22, sy / 2 + 0.005, z + 0.03), (0.1, 0.015, 0.02)), (0.7, 0.7, 0.7), TEX_METAL)
    m.add(*box((-sx / 2 + 0.03, 0, (sz - 0.04) / 2), (0.04, sy - 0.04, sz - 0.04)), _shade(col, 0.9), TEX_WOOD)
    m.add(*box((0, -sy / 2 + 0.02, sz * 0.6), (sx - 0.1, 0.02, sz * 0.5)), _shade(col, 0.85), TEX_WOOD)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_dresser(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2 + 0.04), (sx, sy, sz - 0.08)), col, TEX_WOOD)
    _legs(m, sx, sy, 0.08, 0.05, _shade(col, 0.7), TEX_WOOD, inset=0.02)
    n = 3
    hgt = (sz - 0.12) / n
    for k in range(n):
        z = 0.1 + (k + 0.5) * hgt
        m.add(*box((0, sy / 2 + 0.005, z), (sx - 0.06, 0.015, hgt - 0.03)), _shade(col, 1.1), TEX_WOOD)
        for dx in (-sx / 4, sx / 4):
            m.add(*cylinder((dx, sy / 2 + 0.01, z), 0.018, 0.03, seg=8, axis=1), (0.75, 0.65, 0.35), TEX_METAL)
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)]


def build_tvstand(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz - 0.02), (sx, sy, 0.04)), col, TEX_WOOD)
    m.add(*box((0, 0, 0.04), (sx, sy, 0.08)), _shade(col, 0.8), TEX_WOOD)
    m.add(*box((0, -sy / 2 + 0.01, sz / 2), (sx, 0.02, sz)), _shade(col, 0.85), TEX_WOOD)
    for x in (-sx / 2 + 0.02, 0.0, sx / 2 - 0.02):
        m.add(*box((x, 0, sz / 2), (0.04, sy, sz - 0.08)), _shade(col, 0.9), TEX_WOOD)
    inner = [Surface(-sx / 2 + 0.06, -0.04, -sy / 2 + 0.04, sy / 2 - 0.02, 0.08, clearance=sz - 0.13, inside=True),
             Surface(0.04, sx / 2 - 0.06, -sy / 2 + 0.04, sy / 2 - 0.02, 0.08, clearance=sz - 0.13, inside=True)]
    return m, [Surface(-sx / 2 + 0.03, sx / 2 - 0.03, -sy / 2 + 0.03, sy / 2 - 0.03, sz)] + inner


def build_shelf(s, col):
    sx, sy, sz = s
    m = Mesh()
    return m, _shelf_unit(m, sx, sy, sz, 3, col, TEX_WOOD)


def build_sofa(s, col):
    sx, sy, sz = s
    m = Mesh()
    seat_h = 0.42
    arm = 0.18
    m.add(*box((0, 0.05, seat_h / 2), (sx - 2 * arm, sy - 0.1, seat_h)), col, TEX_FABRIC)
    m.add(*box((0, -sy / 2 + 0.1, sz / 2), (sx, 0.2, sz)), _shade(col, 0.9), TEX_FABRIC)
    for dx in (-1, 1):
        m.add(*box((dx * (sx / 2 - arm / 2), 0, 0.3), (arm, sy, 0.6)), _shade(col, 0.92), TEX_FABRIC)
    n = max(2, int(round((sx - 2 * arm) / 0.7)))
    w = (sx - 2 * arm) / n
    for k in range(n):
        x = -sx / 2 + arm + (k + 0.5) * w
        m.add(*box((x, 0.1, seat_h + 0.05), (w - 0.02, sy - 0.3, 0.1)), _shade(col, 1.08), TEX_FABRIC)
    return m, [Surface(-sx / 2 + arm + 0.02, sx / 2 - arm - 0.02, -sy / 2 + 0.22, sy / 2 - 0.05, seat_h + 0.1)]


def build_armchair(s, col):
    m, surf = build_sofa(s, col)
    return m, surf


def build_chair(s, col):
    sx, sy, sz = s
    m = Mesh()
    seat = 0.46
    m.add(*box((0, 0, seat - 0.02), (sx, sy, 0.04)), col, TEX_WOOD)
    _legs(m, sx, sy, seat - 0.04, 0.04, _shade(col, 0.8), TEX_WOOD, inset=0.01)
    for dx in (-1, 1):
        m.add(*box((dx * (sx / 2 - 0.03), -sy / 2 + 0.02, (seat + sz) / 2), (0.04, 0.04, sz - seat)), col, TEX_WOOD)
    m.add(*box((0, -sy / 2 + 0.02, sz - 0.1), (sx - 0.04, 0.03, 0.16)), col, TEX_WOOD)
    m.add(*box((0, -sy / 2 + 0.02, seat + 0.15), (sx - 0.04, 0.03, 0.05)), col, TEX_WOOD)
    return m, []


def build_bed(s, col):
    sx, sy, sz = s  # sy is the length; the headboard at local -y
    m = Mesh()
    frame = (0.45, 0.3, 0.18)
    m.add(*box((0, 0, 0.16), (sx, sy, 0.22)), frame, TEX_WOOD)
    _legs(m, sx, sy, 0.05, 0.06, frame, TEX_WOOD, inset=0.02)
    m.add(*box((0, 0.02, 0.38), (sx - 0.06, sy - 0.06, 0.22)), (0.94, 0.94, 0.92), TEX_FABRIC)
    m.add(*box((0, 0.22, 0.5), (sx - 0.02, sy - 0.5, 0.04)), col, TEX_FABRIC)  # duvet
    m.add(*box((0, -sy / 2 + 0.04, sz / 2 + 0.05), (sx + 0.04, 0.08, sz - 0.1)), frame, TEX_WOOD)
    top = 0.52
    return m, [Surface(-sx / 2 + 0.1, sx / 2 - 0.1, -sy / 2 + 0.15, sy / 2 - 0.1, top)]


def build_sink(s, col):
    """Sink on its base cabinet: a basin recessed into the top with a faucet; objects go ``in``.

    ``sz`` is the full height (rim at ``sz``); the basin is 0.18 m deep.
    """
    sx, sy, sz = s
    m = Mesh()
    t = 0.02
    depth = min(0.18, sz * 0.8)
    bottom = sz - depth
    body = (0.95, 0.93, 0.88)
    if bottom > 0.05:
        m.add(*box((0, -0.02, bottom / 2), (sx - 0.02, sy - 0.04, bottom)), body, TEX_PLAIN)
        for dx in (-1, 1):
            m.add(*box((dx * sx / 4, sy / 2 - 0.015, bottom / 2 + 0.05), (sx / 2 - 0.03, 0.02, bottom - 0.14)),
                  _shade(body, 0.93), TEX_PLAIN)
    m.add(*box((0, 0, bottom + t / 2), (sx - 0.08, sy - 0.1, t)), _shade(col, 0.85), TEX_METAL)
    rim = 0.04
    for dx in (-1, 1):
        m.add(*box((dx * (sx / 2 - rim / 2), 0, bottom + depth / 2), (rim, sy, depth)), col, TEX_METAL)
    m.add(*box((0, sy / 2 - rim / 2, bottom + depth / 2), (sx - 2 * rim, rim, depth)), col, TEX_METAL)
    m.add(*box((0, -sy / 2 + 0.05, bottom + depth / 2), (sx - 2 * rim, 0.1, depth)), col, TEX_METAL)
    m.add(*cylinder((0, -sy / 2 + 0.05, sz), 0.016, 0.28, seg=8), (0.8, 0.8, 0.82), TEX_METAL)
    m.add(*cylinder((0, -sy / 2 + 0.05, sz + 0.26), 0.013, 0.16, seg=8, axis=1), (0.8, 0.8, 0.82), TEX_METAL)
    return m, [Surface(-sx / 2 + rim + 0.02, sx / 2 - rim - 0.02, -sy / 2 + 0.12, sy / 2 - rim - 0.02, bottom + t,
                       clearance=0.45, inside=True)]


def build_toilet(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0.05, 0), 0.13, 0.17, 0.38, seg=14), col, TEX_PLAIN)
    m.add(*cylinder((0, 0.07, 0.38), 0.2, 0.04, seg=14), _shade(col, 0.97), TEX_PLAIN)
    m.add(*box((0, -sy / 2 + 0.1, 0.58), (sx, 0.2, 0.4)), col, TEX_PLAIN)
    m.add(*box((0, -sy / 2 + 0.1, sz - 0.015), (sx + 0.02, 0.22, 0.03)), _shade(col, 0.95), TEX_PLAIN)
    return m, [Surface(-sx / 2 + 0.02, sx / 2 - 0.02, -sy / 2 + 0.02, -sy / 2 + 0.19, sz)]


def build_bathtub(s, col):
    sx, sy, sz = s
    m = Mesh()
    t = 0.08
    m.add(*box((0, 0, 0.05), (sx, sy, 0.1)), col, TEX_PLAIN)
    for dx in (-1, 1):
        m.add(*box((dx * (sx / 2 - t / 2), 0, sz / 2), (t, sy, sz)), col, TEX_PLAIN)
    for dy in (-1, 1):
        m.add(*box((0, dy * (sy / 2 - t / 2), sz / 2), (sx - 2 * t, t, sz)), col, TEX_PLAIN)
    m.add(*cylinder((sx / 2 - 0.04, 0, sz), 0.015, 0.2, seg=8), (0.8, 0.8, 0.82), TEX_METAL)
    return m, [Surface(-sx / 2 + t + 0.03, sx / 2 - t - 0.1, -sy / 2 + t + 0.03, sy / 2 - t - 0.03, 0.1,
                       clearance=sz, inside=True)]


def build_television(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, 0.01), (sx * 0.35, sy, 0.02)), (0.1, 0.1, 0.1), TEX_PLAIN)
    m.add(*box((0, 0, 0.08), (0.06, 0.03, 0.14)), (0.1, 0.1, 0.1), TEX_PLAIN)
    m.add(*box((0, 0, 0.14 + (sz - 0.14) / 2), (sx, 0.05, sz - 0.14)), (0.08, 0.08, 0.09), TEX_PLAIN)
    m.add(*box((0, 0.026, 0.14 + (sz - 0.14) / 2), (sx - 0.04, 0.002, sz - 0.18)), col, TEX_SCREEN)
    return m, []


def build_stove_burner(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz * 0.5, seg=16), col, TEX_METAL)
    m.add(*cylinder((0, 0, sz * 0.5), sx * 0.32, sz * 0.5, seg=16), (0.05, 0.05, 0.05), TEX_PLAIN)
    for a in range(4):
        ang = a * np.pi / 2
        m.add(*box((np.cos(ang) * sx * 0.3, np.sin(ang) * sx * 0.3, sz * 0.9), (0.03 + 0.1 * abs(np.cos(ang)),
                                                                            0.03 + 0.1 * abs(np.sin(ang)), 0.012)),
              (0.1, 0.1, 0.1), TEX_METAL)
    return m, [Surface(-sx * 0.3, sx * 0.3, -sy * 0.3, sy * 0.3, sz)]


def build_floor_lamp(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx * 0.4, 0.03, seg=12), (0.2, 0.2, 0.2), TEX_METAL)
    m.add(*cylinder((0, 0, 0.03), 0.015, sz - 0.35, seg=8), (0.3, 0.3, 0.3), TEX_METAL)
    m.add(*frustum((0, 0, sz - 0.35), sx / 2, sx / 3, 0.35, seg=14), col, TEX_FABRIC)
    return m, []


def build_garbage_can(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.42, sx / 2, sz, seg=14), col, TEX_METAL)
    return m, []


# ---------------------------------------------------------------------------------------------
# Small objects
# ---------------------------------------------------------------------------------------------
def build_apple(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*sphere((0, 0, sz * 0.45), sx / 2, 6, 10, squash=(1, 1, 0.9 * sz / sx)), col, TEX_NOISE)
    m.add(*cylinder((0, 0, sz * 0.85), 0.004, sz * 0.15, seg=5), (0.35, 0.22, 0.1), TEX_PLAIN)
    return m, []


def build_tomato(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*sphere((0, 0, sz / 2), sx / 2, 6, 10, squash=(1, 1, sz / sx)), col, TEX_NOISE)
    m.add(*cylinder((0, 0, sz * 0.95), sx * 0.15, 0.008, seg=6), (0.2, 0.5, 0.15), TEX_PLAIN)
    return m, []


def build_mug(s, col):
    sx, sy, sz = s
    r = sx * 0.36
    m = Mesh()
    m.add(*frustum((0, 0, 0), r, r, sz, seg=14, caps=False), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, 0), r, 0.008, seg=14), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, sz * 0.85), r * 0.85, 0.004, seg=14), (0.25, 0.15, 0.08), TEX_PLAIN)  # coffee
    m.add(*torus_arc((r, 0, sz * 0.5), sz * 0.26, 0.008, -np.pi / 2, np.pi / 2, seg=8, tube=5), col, TEX_PLAIN)
    return m, []


def build_cup(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.32, sx / 2, sz, seg=14, caps=False), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, 0), sx * 0.32, 0.006, seg=14), col, TEX_PLAIN)
    return m, []


def build_bowl(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.28, sx / 2, sz, seg=16, caps=False), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, 0), sx * 0.28, 0.008, seg=16), col, TEX_PLAIN)
    return m, []


def build_plate(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.35, sx / 2, sz, seg=18), col, TEX_PLAIN)
    return m, []


def build_pot(s, col):
    sx, sy, sz = s
    r = sx * 0.36
    m = Mesh()
    m.add(*cylinder((0, 0, 0), r, sz * 0.85, seg=16), col, TEX_METAL)
    m.add(*cylinder((0, 0, sz * 0.85), r * 1.03, 0.015, seg=16), _shade(col, 0.8), TEX_METAL)
    m.add(*cylinder((0, 0, sz * 0.86), 0.012, sz * 0.14, seg=6), (0.1, 0.1, 0.1), TEX_PLAIN)
    for dx in (-1, 1):
        m.add(*box((dx * (r + 0.035), 0, sz * 0.7), (0.07, 0.025, 0.02)), (0.1, 0.1, 0.1), TEX_PLAIN)
    return m, []


def build_pan(s, col):
    sx, sy, sz = s  # sx includes the handle
    r = sy / 2
    m = Mesh()
    cx = -sx / 2 + r
    m.add(*frustum((cx, 0, 0), r * 0.85, r, sz * 0.8, seg=16), col, TEX_METAL)
    m.add(*box((cx + r + (sx - 2 * r) / 2, 0, sz * 0.7), (sx - 2 * r, 0.03, 0.02)), (0.08, 0.08, 0.08), TEX_PLAIN)
    return m, []


def build_kettle(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.4, sx * 0.3, sz * 0.75, seg=14), col, TEX_METAL)
    m.add(*torus_arc((0, 0, sz * 0.75), sx * 0.22, 0.01, 0.2, np.pi - 0.2, seg=8, tube=5), (0.1, 0.1, 0.1), TEX_PLAIN)
    m.add(*frustum((sx * 0.3, 0, sz * 0.3), 0.02, 0.012, sz * 0.4, seg=6, axis=2), col, TEX_METAL)
    return m, []


def build_bread(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz * 0.35), (sx, sy, sz * 0.7)), col, TEX_NOISE)
    m.add(*cylinder((-sx / 2, 0, sz * 0.65), sy / 2, sx, seg=12, axis=0), _shade(col, 0.85), TEX_NOISE)
    return m, []


def build_knife(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((-sx * 0.3, 0, sz / 2), (sx * 0.4, sy, sz)), (0.12, 0.1, 0.08), TEX_PLAIN)
    m.add(*box((sx * 0.2, 0, sz * 0.4), (sx * 0.6, sy * 0.8, sz * 0.5)), col, TEX_METAL)
    return m, []


def build_book(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, TEX_PLAIN)
    m.add(*box((0.005, 0, sz / 2), (sx - 0.01, sy + 0.002, sz - 0.008)), (0.95, 0.93, 0.86), TEX_PAPER)
    m.add(*box((-sx / 2 + 0.004, 0, sz / 2), (0.012, sy + 0.004, sz + 0.002)), _shade(col, 0.8), TEX_PLAIN)
    return m, []


def build_laptop(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, 0.01), (sx, sy * 0.55, 0.02)), col, TEX_METAL)
    m.add(*box((0, 0.02, 0.021), (sx * 0.85, sy * 0.3, 0.002)), (0.15, 0.15, 0.16), TEX_PLAIN)
    h = sz - 0.02
    m.add(*box((0, -sy * 0.26, 0.02 + h / 2), (sx, 0.012, h)), col, TEX_METAL)
    m.add(*box((0, -sy * 0.26 + 0.007, 0.02 + h / 2), (sx * 0.9, 0.002, h * 0.85)), (0.2, 0.35, 0.6), TEX_SCREEN)
    return m, []


def build_flat(s, col, tex=TEX_PLAIN, screen=None):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, tex)
    if screen is not None:
        m.add(*box((0, 0, sz + 0.0005), (sx * 0.85, sy * 0.8, 0.001)), screen, TEX_SCREEN)
    return m, []


def build_cellphone(s, col):
    return build_flat(s, col, TEX_PLAIN, screen=(0.1, 0.12, 0.2))


def build_remote(s, col):
    sx, sy, sz = s
    m, _ = build_flat(s, col)
    for k in range(4):
        m.add(*box((-sx * 0.3 + k * sx * 0.18, 0, sz + 0.003), (0.012, sy * 0.5, 0.006)), (0.7, 0.1, 0.1), TEX_PLAIN)
    return m, []


def build_keychain(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*torus_arc((-sx * 0.25, 0, sz / 2), sy * 0.35, 0.003, 0, 2 * np.pi, seg=10, tube=4, plane="xz"), col, TEX_METAL)
    m.add(*box((sx * 0.2, 0, sz / 2), (sx * 0.5, sy * 0.3, sz)), (0.75, 0.7, 0.45), TEX_METAL)
    return m, []


def build_pillow(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*sphere((0, 0, sz / 2), 0.5, 5, 12, squash=(sx, sy, sz)), col, TEX_FABRIC)
    return m, []


def build_vase(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.3, sx / 2, sz * 0.45, seg=14), col, TEX_PLAIN)
    m.add(*frustum((0, 0, sz * 0.45), sx / 2, sx * 0.2, sz * 0.35, seg=14), col, TEX_PLAIN)
    m.add(*frustum((0, 0, sz * 0.8), sx * 0.2, sx * 0.3, sz * 0.2, seg=14), col, TEX_PLAIN)
    return m, []


def build_statue(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz * 0.06), (sx, sy, sz * 0.12)), (0.2, 0.2, 0.2), TEX_NOISE)
    m.add(*frustum((0, 0, sz * 0.12), sx * 0.3, sx * 0.18, sz * 0.55, seg=10), col, TEX_NOISE)
    m.add(*sphere((0, 0, sz * 0.8), min(sx, sy) * 0.3, 5, 8, squash=(1, 1, 1.2)), col, TEX_NOISE)
    return m, []


def build_box(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, TEX_PAPER)
    m.add(*box((0, 0, sz + 0.001), (0.05, sy + 0.002, 0.002)), _shade(col, 0.7), TEX_PLAIN)  # tape
    return m, []


def build_alarm_clock(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, -sy / 2, sz / 2), min(sx, sz) / 2 * 0.95, sy, seg=14, axis=1), col, TEX_PLAIN)
    m.add(*cylinder((0, sy / 2, sz / 2), min(sx, sz) / 2 * 0.8, 0.004, seg=14, axis=1), (0.95, 0.95, 0.9), TEX_PLAIN)
    for dx in (-1, 1):
        m.add(*sphere((dx * sx * 0.3, 0, sz * 0.95), sx * 0.12, 4, 6), (0.8, 0.75, 0.4), TEX_METAL)
    return m, []


def build_cd(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz, seg=18), col, TEX_METAL)
    return m, []


def build_teddy(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*sphere((0, 0, sz * 0.3), 0.5, 5, 10, squash=(sx * 0.8, sy * 0.8, sz * 0.55)), col, TEX_FABRIC)
    m.add(*sphere((0, 0, sz * 0.75), sx * 0.28, 5, 10), col, TEX_FABRIC)
    for dx in (-1, 1):
        m.add(*sphere((dx * sx * 0.2, 0, sz * 0.95), sx * 0.09, 4, 6), _shade(col, 0.8), TEX_FABRIC)
        m.add(*sphere((dx * sx * 0.35, sy * 0.1, sz * 0.35), sx * 0.12, 4, 6), col, TEX_FABRIC)
        m.add(*sphere((dx * sx * 0.2, sy * 0.3, sz * 0.08), sx * 0.13, 4, 6), col, TEX_FABRIC)
    return m, []


def build_soap_bottle(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz * 0.72, seg=12), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, sz * 0.72), sx * 0.15, sz * 0.18, seg=8), (0.95, 0.95, 0.95), TEX_PLAIN)
    m.add(*box((sx * 0.12, 0, sz * 0.94), (sx * 0.4, 0.015, 0.02)), (0.95, 0.95, 0.95), TEX_PLAIN)
    return m, []


def build_spray_bottle(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx * 0.4, sz * 0.65, seg=12), col, TEX_PLAIN)
    m.add(*frustum((0, 0, sz * 0.65), sx * 0.4, sx * 0.15, sz * 0.1, seg=10), col, TEX_PLAIN)
    m.add(*box((sx * 0.05, 0, sz * 0.85), (sx * 0.5, sx * 0.25, sz * 0.12)), (0.1, 0.1, 0.1), TEX_PLAIN)
    m.add(*box((-sx * 0.1, 0, sz * 0.7), (sx * 0.12, sx * 0.12, sz * 0.15)), (0.1, 0.1, 0.1), TEX_PLAIN)
    return m, []


def build_bottle(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz * 0.6, seg=12), col, TEX_PLAIN)
    m.add(*frustum((0, 0, sz * 0.6), sx / 2, sx * 0.16, sz * 0.15, seg=12), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, sz * 0.75), sx * 0.16, sz * 0.25, seg=8), col, TEX_PLAIN)
    return m, []


def build_toilet_paper(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz, seg=14), col, TEX_PAPER)
    m.add(*cylinder((0, 0, sz), sx * 0.2, 0.002, seg=10), (0.6, 0.5, 0.4), TEX_PLAIN)
    return m, []


def build_candle(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx / 2, sz * 0.9, seg=12), col, TEX_PLAIN)
    m.add(*cylinder((0, 0, sz * 0.9), 0.003, sz * 0.1, seg=5), (0.1, 0.1, 0.1), TEX_PLAIN)
    return m, []


def build_towel(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, TEX_FABRIC)
    m.add(*box((0, sy * 0.3, sz / 2), (sx + 0.002, 0.02, sz + 0.002)), _shade(col, 0.75), TEX_FABRIC)
    return m, []


def build_soap_bar(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*box((0, 0, sz / 2), (sx, sy, sz)), col, TEX_NOISE)
    return m, []


def build_watch(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((0, 0, 0), sx * 0.3, sz, seg=12), (0.8, 0.8, 0.82), TEX_METAL)
    m.add(*box((0, 0, 0.002), (sx * 0.25, sy, 0.004)), col, TEX_PLAIN)
    return m, []


def build_pen(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*cylinder((-sx / 2, 0, sz / 2), sz / 2, sx * 0.9, seg=6, axis=0), col, TEX_PLAIN)
    m.add(*frustum((sx * 0.4, 0, sz / 2), sz / 2, 0.0, sx * 0.1, seg=6, axis=0), (0.1, 0.1, 0.1), TEX_PLAIN)
    return m, []


def build_potted_plant(s, col):
    sx, sy, sz = s
    m = Mesh()
    m.add(*frustum((0, 0, 0), sx * 0.3, sx * 0.4, sz * 0.4, seg=12), (0.7, 0.35, 0.2), TEX_NOISE)
    m.add(*sphere((0, 0, sz * 0.68), sx / 2, 5, 10, squash=(1, 1, 0.6 * sz / sx)), col, TEX_NOISE)
    return m, []


BUILDERS = {
    "CounterTop": build_countertop, "Cabinet": build_cabinet, "Fridge": build_fridge,
    "DiningTable": build_dining_table, "CoffeeTable": build_coffee_table, "SideTable": build_side_table,
    "Desk": build_desk, "Dresser": build_dresser, "TVStand": build_tvstand, "Shelf": build_shelf,
    "Sofa": build_sofa, "ArmChair": build_armchair, "Chair": build_chair, "Bed": build_bed, "Sink": build_sink,
    "Toilet": build_toilet, "Bathtub": build_bathtub, "Television": build_television,
    "FloorLamp": build_floor_lamp, "StoveBurner": build_stove_burner, "GarbageCan": build_garbage_can,
    "Apple": build_apple, "Tomato": build_tomato, "Mug": build_mug, "Cup": build_cup, "Bowl": build_bowl,
    "Plate": build_plate, "Pot": build_pot, "Pan": build_pan, "Kettle": build_kettle, "Bread": build_bread,
    "Knife": build_knife, "Book": build_book, "Laptop": build_laptop, "CellPhone": build_cellphone,
    "RemoteControl": build_remote, "KeyChain": build_keychain, "Pillow": build_pillow, "Vase": build_vase,
    "Statue": build_statue, "Box": build_box, "AlarmClock": build_alarm_clock, "CD": build_cd,
    "TeddyBear": build_teddy, "SoapBar": build_soap_bar, "SoapBottle": build_soap_bottle,
    "ToiletPaper": build_toilet_paper, "SprayBottle": build_spray_bottle, "Candle": build_candle,
    "Towel": build_towel, "Bottle": build_bottle, "WineBottle": build_bottle, "Watch": build_watch,
    "Pen": build_pen, "HousePlant": build_potted_plant,
}


def build(object_type: str, size, color) -> tuple[Mesh, list[Surface]]:
    """Mesh and support surfaces of ``object_type`` with size ``(sx, sy, sz)`` metres and base colour."""
    if object_type not in BUILDERS:
        raise KeyError(f"no mesh builder for object type {object_type!r}")
    s = tuple(float(v) for v in size)
    if len(s) != 3 or min(s) <= 0:
        raise ValueError(f"object size must be three positive numbers, got {size}")
    m, surf = BUILDERS[object_type](s, tuple(float(c) for c in color))
    z0 = float(m.vertices[:, 2].min())
    if abs(z0) > 1e-9:  # keep the convention: the bottom is at z = 0
        m.vertices[:, 2] -= z0
        surf = [Surface(u.x0, u.x1, u.y0, u.y1, u.z - z0, u.clearance, u.inside) for u in surf]
    return m, surf
