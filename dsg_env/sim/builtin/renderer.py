"""Ray-casting renderer of built-in scenes (open3d ``RaycastingScene``): RGB, planar depth, instances.

Hit processing and shading are numba kernels over the pixels with per-triangle attributes precomputed
when the scene is compiled: base colour, texture kind, a texture frame that moves with its object
(so textures stick to objects when they are relocated), flat normals and instance id. Textures
(wood grain, fabric weave, tiles, value noise, brushed metal, paper lines, plaster) are periodic
tables looked up at the hit point. Lighting is Lambertian: a ceiling point light, two directional
lights and an ambient term, optionally with ray-cast shadows of the point light.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import open3d as o3d
from scipy import ndimage

from dsg_env.geometry import intrinsics_from_fov
from dsg_env.sim.builtin.meshes import (
    TEX_FABRIC,
    TEX_METAL,
    TEX_NOISE,
    TEX_PAPER,
    TEX_PLAIN,
    TEX_PLASTER,
    TEX_SCALE,
    TEX_SCREEN,
    TEX_TILES,
    TEX_WOOD,
    TEXTURE_NAMES,
)
from dsg_env.sim.builtin.rooms import Scene, yaw_matrix

__all__ = ["CompiledScene", "make_textures", "RenderConfig", "Renderer", "TEX_RES", "textures"]

TEX_RES = 256


@dataclass
class RenderConfig:
    """Renderer settings.

    Attributes:
        width, height: image size in pixels (> 0). Default 300x300 like AI2-THOR.
        fov: vertical field of view in degrees, in (0, 180). Default 90 like AI2-THOR.
        ambient: ambient light term.
        shadows: cast shadow rays towards the ceiling light (slower, prettier).
        depth_noise_std: std of multiplicative Gaussian depth noise (0 = off), metres per metre.
        depth_dropout: fraction of depth pixels set to 0 (holes).
        far: far clip in metres (AI2-THOR's camera far plane is 20 m); beyond it depth is 0.
        nthreads: open3d ray-casting threads (0 = all cores).
    """

    width: int = 300
    height: int = 300
    fov: float = 90.0
    ambient: float = 0.32
    shadows: bool = False
    depth_noise_std: float = 0.0
    depth_dropout: float = 0.0
    far: float = 20.0
    nthreads: int = 0

    def validate(self) -> RenderConfig:
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"image size must be positive, got width={self.width}, height={self.height}")
        if not (0.0 < float(self.fov) < 180.0):
            raise ValueError(f"fieldOfView must be in (0, 180) degrees, got {self.fov}")
        if self.depth_noise_std < 0 or not (0.0 <= self.depth_dropout < 1.0):
            raise ValueError("depth_noise_std must be >= 0 and depth_dropout in [0, 1)")
        return self


def _periodic_noise(rng, res, sigma):
    n = rng.standard_normal((res, res))
    n = ndimage.gaussian_filter(n, sigma, mode="wrap")
    return (n - n.mean()) / (n.std() + 1e-9)


def make_textures(res: int = TEX_RES) -> np.ndarray:
    """``[n_kinds, res, res]`` float32 intensity multipliers around 1 (fixed seed: deterministic)."""
    rng = np.random.default_rng(1234)
    u = (np.arange(res) + 0.5) / res
    U, V = np.meshgrid(u, u, indexing="xy")  # [v, u]
    tex = np.ones((len(TEXTURE_NAMES), res, res), np.float32)
    n_fine = _periodic_noise(rng, res, 1.0)
    n_mid = _periodic_noise(rng, res, 4.0)
    n_big = _periodic_noise(rng, res, 16.0)
    tex[TEX_PLAIN] = 1.0 + 0.025 * n_mid + 0.015 * n_fine
    # wood: planks (seams along u every quarter period) with rings distorted by low-frequency noise
    plank = np.floor(V * 4)
    shift = np.random.default_rng(3).uniform(0, 1, 4)[plank.astype(int) % 4]
    rings = np.sin(2 * np.pi * (3 * U + shift * 3 + 0.35 * n_big + 0.08 * n_mid))
    fib = _periodic_noise(rng, res, 0.7)
    fib = ndimage.gaussian_filter(fib, (0.4, 8.0), mode="wrap")
    seam = ((V * 4) % 1.0) < 0.02
    tex[TEX_WOOD] = np.where(seam, 0.7, 1.0 + 0.06 * rings + 0.05 * fib / (fib.std() + 1e-9) + 0.03 * shift - 0.015)
    # fabric: weave
    weave = np.sin(2 * np.pi * 16 * U) * np.sin(2 * np.pi * 16 * V)
    tex[TEX_FABRIC] = 1.0 + 0.07 * weave + 0.06 * n_fine + 0.04 * n_mid
    # tiles: 3x3 tiles per period with grout lines and a per-tile tint
    k = 3
    fu, fv = (U * k) % 1.0, (V * k) % 1.0
    grout = (fu < 0.035) | (fv < 0.035)
    tile_id = (np.floor(U * k) * 7 + np.floor(V * k) * 13).astype(int)
    tint = np.random.default_rng(7).uniform(-0.05, 0.05, 64)[tile_id % 64]
    tex[TEX_TILES] = np.where(grout, 0.62, 1.0 + tint + 0.02 * n_mid)
    tex[TEX_NOISE] = 1.0 + 0.05 * n_mid + 0.04 * n_fine + 0.03 * n_big
    brushed = ndimage.gaussian_filter(rng.standard_normal((res, res)), (0.4, 10.0), mode="wrap")
    tex[TEX_METAL] = 1.0 + 0.05 * brushed / (brushed.std() + 1e-9) + 0.04 * n_big
    lines = (np.sin(2 * np.pi * 8 * V) > 0.85).astype(np.float32)
    tex[TEX_PAPER] = 1.0 - 0.08 * lines + 0.02 * n_fine
    tex[TEX_SCREEN] = 1.0 + 0.12 * np.clip(1.0 - 2 * np.abs(U - V), 0, 1) + 0.02 * n_fine
    tex[TEX_PLASTER] = 1.0 + 0.012 * n_mid + 0.015 * n_fine + 0.012 * n_big
    return np.clip(tex, 0.3, 1.5).astype(np.float32)


_TEXTURES: np.ndarray | None = None


def textures() -> np.ndarray:
    global _TEXTURES
    if _TEXTURES is None:
        _TEXTURES = make_textures()
    return _TEXTURES


class CompiledScene:
    """The scene as one triangle soup with per-triangle attributes, and its open3d ray caster.

    Attributes:
        vertices: ``[V, 3]`` float32 world vertices.
        triangles: ``[F, 3]`` int32.
        instance: ``[F + 1]`` int32 instance id per triangle (last entry 0 for misses).
        color: ``[F + 1, 3]`` float32 base colour.
        texture: ``[F + 1]`` int64 texture kind.
        normal: ``[F + 1, 3]`` float32 unit normals.
        tex_u, tex_v: ``[F + 1, 3]`` float32 texture axes (texture periods per metre folded in).
        tex_o: ``[F + 1, 3]`` float32 texture origin (the owning object's position).
    """

    def __init__(self, scene: Scene):
        verts, tris, inst, col, tex, tu, tv, to = [], [], [], [], [], [], [], []
        off = 0
        for o in scene.objects:
            if not o.enabled or o.mesh.n_triangles == 0:
                continue
            m = o.mesh
            R = yaw_matrix(o.yaw)
            v = m.vertices @ R.T + o.pos
            verts.append(v)
            tris.append(m.triangles + off)
            off += len(v)
            n = len(m.triangles)
            inst.append(np.full(n, o.instance_id, np.int32))
            col.append(m.colors)
            tex.append(m.textures.astype(np.int64))
            # texture frame from the local normal's dominant axis, carried by the object's rotation
            lv = m.vertices[m.triangles]
            ln = np.cross(lv[:, 1] - lv[:, 0], lv[:, 2] - lv[:, 0])
            ax = np.argmax(np.abs(ln), axis=1)
            eye = np.eye(3)
            scale = np.array([TEX_SCALE[int(t)] for t in range(len(TEXTURE_NAMES))])[m.textures.astype(int)]
            ua = eye[(ax + 1) % 3] * scale[:, None]
            va = eye[(ax + 2) % 3] * scale[:, None]
            # wood: grain along the longer horizontal extent for vertical faces reads more natural
            tu.append(ua @ R.T)
            tv.append(va @ R.T)
            to.append(np.tile(o.pos, (n, 1)))
        self.vertices = np.concatenate(verts).astype(np.float32)
        self.triangles = np.concatenate(tris).astype(np.int32)
        F = len(self.triangles)
        tri_v = self.vertices[self.triangles].astype(np.float64)
        nrm = np.cross(tri_v[:, 1] - tri_v[:, 0], tri_v[:, 2] - tri_v[:, 0])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12

        def pad(a, fill=0):
            a = np.concatenate(a) if isinstance(a, list) else a
            extra = np.full((1,) + a.shape[1:], fill, dtype=a.dtype)
            return np.concatenate([a, extra])

        self.instance = pad(inst)
        self.color = pad(col).astype(np.float32)
        self.texture = pad(tex)
        self.normal = pad(nrm.astype(np.float32))
        self.tex_u = pad(tu).astype(np.float32)
        self.tex_v = pad(tv).astype(np.float32)
        self.tex_o = pad(to).astype(np.float32)
        self.n_triangles = F
        self.raycaster = o3d.t.geometry.RaycastingScene()
        self.raycaster.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        self.light = np.array([scene.width / 2, scene.depth / 2, scene.height - 0.1], np.float32)


class Renderer:
    """Renders a :class:`CompiledScene` from a camera pose.

    Args:
        config: :class:`RenderConfig`.
    """

    def __init__(self, config: RenderConfig | None = None):
        self.config = (config or RenderConfig()).validate()
        c = self.config
        self.K = intrinsics_from_fov(c.width, c.height, c.fov)
        H, W = int(c.height), int(c.width)
        cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        # camera-frame directions with unit z: the ray parameter t is the planar depth
        self._dirs_c = np.stack([(cols - self.K[0, 2]) / self.K[0, 0], (rows - self.K[1, 2]) / self.K[1, 1],
                                 np.ones_like(cols)], -1).reshape(-1, 3).astype(np.float32)
        self._rays = np.empty((H * W, 6), np.float32)
        self._dirs = np.empty((H * W, 3), np.float32)
        self._tex = textures()
        d1 = np.array([0.35, -0.25, 0.9], np.float32)
        d2 = np.array([-0.5, 0.6, 0.4], np.float32)
        self._dl = np.stack([d1 / np.linalg.norm(d1), d2 / np.linalg.norm(d2)]).astype(np.float32)
        self._dw = np.array([0.22, 0.12], np.float32)

    def render(self, cs: CompiledScene, T_wc: np.ndarray, rng: np.random.Generator | None = None,
               want_rgb: bool = True):
        """Render one view.

        Args:
            cs: compiled scene.
            T_wc: ``[4, 4]`` camera-to-world pose (OpenCV axes).
            rng: generator for sensor noise (only used when noise is configured).
            want_rgb: skip shading when False (depth and instances only).

        Returns:
            ``(rgb [H, W, 3] uint8 | None, depth [H, W] float32, instance [H, W] int32)``.
        """
        c = self.config
        H, W = int(c.height), int(c.width)
        T = np.asarray(T_wc, dtype=np.float32)
        R, t = T[:3, :3], T[:3, 3]
        dirs = self._rotate_dirs(R)
        self._rays[:, :3] = t
        self._rays[:, 3:] = dirs
        n_pix = H * W
        depth = np.empty(n_pix, np.float32)
        inst = np.empty(n_pix, np.int32)
        rgb = np.empty((n_pix, 3), np.uint8) if want_rgb else None
        origin = np.ascontiguousarray(t)
        th, prim = self._cast(cs)
        tri = np.empty(n_pix, np.int64)
        _post_kernel(th, prim, np.float32(c.far), cs.n_triangles, cs.instance, tri, depth, inst)
        if want_rgb:
            shadow = np.ones(n_pix, np.float32)
            if c.shadows:
                shadow = self._shadow(cs, tri, tri != cs.n_triangles, th, dirs, t)
            self._shade_into(cs, tri, depth, dirs, origin, shadow, rgb)
        if c.depth_noise_std > 0 or c.depth_dropout > 0:
            hit = tri != cs.n_triangles
            rng = rng if rng is not None else np.random.default_rng(0)
            if c.depth_noise_std > 0:
                depth = depth * (1.0 + c.depth_noise_std * rng.standard_normal(depth.shape).astype(np.float32))
                depth = np.where(hit, np.maximum(depth, 1e-3), 0.0).astype(np.float32)
            if c.depth_dropout > 0:
                depth[rng.random(depth.shape) < c.depth_dropout] = 0.0
        out_rgb = None if rgb is None else rgb.reshape(H, W, 3)
        return out_rgb, depth.reshape(H, W), inst.reshape(H, W)

    def render_pixels(self, cs: CompiledScene, T_wc: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planar depth and instance of the flat pixel indices ``pixels`` (row-major) of the view
        :meth:`render` would give (the same rays; no noise, no shading): ``(depth [n], instance [n])``.
        Casting only the pixels a question needs (a box's projection) costs a fraction of a frame."""
        c = self.config
        T = np.asarray(T_wc, dtype=np.float32)
        idx = np.asarray(pixels, np.int64)
        rays = np.empty((len(idx), 6), np.float32)
        rays[:, :3] = T[:3, 3]
        rays[:, 3:] = self._rotate_dirs(T[:3, :3])[idx]
        ans = cs.raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=int(c.nthreads))
        th, prim = ans["t_hit"].numpy(), ans["primitive_ids"].numpy()
        depth = np.empty(len(idx), np.float32)
        inst = np.empty(len(idx), np.int32)
        _post_kernel(th, prim, np.float32(c.far), cs.n_triangles, cs.instance, np.empty(len(idx), np.int64), depth, inst)
        return depth, inst

    def _rotate_dirs(self, R: np.ndarray) -> np.ndarray:
        """Camera ray directions in the world frame (``dirs_c @ R^T``), into a reused buffer.

        Row blocks keep OpenBLAS on its single-threaded path: its threaded sgemm for this
        ``[HW, 3] x [3, 3]`` product was ~50x slower on shared cores; the result is bitwise the same.
        """
        out = self._dirs
        RT = np.ascontiguousarray(R.T)
        for a in range(0, len(out), _DIR_BLOCK):
            np.matmul(self._dirs_c[a:a + _DIR_BLOCK], RT, out=out[a:a + _DIR_BLOCK])
        return out

    def _cast(self, cs: CompiledScene):
        ans = cs.raycaster.cast_rays(o3d.core.Tensor.from_numpy(self._rays), nthreads=int(self.config.nthreads))
        return ans["t_hit"].numpy(), ans["primitive_ids"].numpy()

    def _shadow(self, cs: CompiledScene, tri, hit, th, dirs, origin) -> np.ndarray:
        """Per-pixel point-light visibility: 0.25 where a shadow ray towards the ceiling light is blocked."""
        c = self.config
        shadow = np.ones(len(tri), np.float32)
        idx = np.nonzero(hit)[0]
        p = origin + dirs[idx] * th[idx, None]
        n = cs.normal[tri[idx]]
        flip = np.einsum("ij,ij->i", n, dirs[idx]) > 0
        n = np.where(flip[:, None], -n, n)
        L = cs.light - p
        dist = np.linalg.norm(L, axis=1)
        sr = np.concatenate([p + n * 2e-3, L / (dist[:, None] + 1e-9)], axis=1).astype(np.float32)
        s_ans = cs.raycaster.cast_rays(o3d.core.Tensor(sr), nthreads=int(c.nthreads))
        blocked = s_ans["t_hit"].numpy() < dist - 0.05
        shadow[idx[blocked]] = 0.25
        return shadow

    def _shade_into(self, cs: CompiledScene, tri, th, dirs, origin, shadow, out):
        _shade_kernel(tri, th, dirs, origin, cs.normal, cs.color, cs.texture, cs.tex_u, cs.tex_v, cs.tex_o,
                      self._tex, cs.light, self._dl, self._dw, np.float32(self.config.ambient), shadow,
                      cs.n_triangles, out)


_DIR_BLOCK = 16384


@numba.njit(cache=True, nogil=True)
def _post_kernel(th, prim, far, miss, instance, tri, depth, inst):  # pragma: no cover - compiled
    """Hit test (finite and nearer than ``far``), triangle index (``miss`` for none), planar depth, instance."""
    for i in range(th.shape[0]):
        t = th[i]
        if np.isfinite(t) and t < far:
            tri[i] = prim[i]
            depth[i] = t
        else:
            tri[i] = miss
            depth[i] = 0.0
        inst[i] = instance[tri[i]]


@numba.njit(cache=True, fastmath=True, nogil=True)
def _shade_kernel(tri, th, dirs, origin, normal, color, texture, tex_u, tex_v, tex_o, tex, light, dl, dw, ambient,
                  shadow, miss, out):  # pragma: no cover - compiled
    """Per-pixel Lambert shading with procedural texture lookup (see ``Renderer.render``)."""
    res = tex.shape[1]
    for i in range(tri.shape[0]):
        t = tri[i]
        if t == miss:
            out[i, 0] = 20
            out[i, 1] = 20
            out[i, 2] = 26
            continue
        dx, dy, dz = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        px = origin[0] + dx * th[i]
        py = origin[1] + dy * th[i]
        pz = origin[2] + dz * th[i]
        nx, ny, nz = normal[t, 0], normal[t, 1], normal[t, 2]
        ndd = nx * dx + ny * dy + nz * dz
        if ndd > 0:  # two-sided: face the camera
            nx, ny, nz, ndd = -nx, -ny, -nz, -ndd
        rx, ry, rz = px - tex_o[t, 0], py - tex_o[t, 1], pz - tex_o[t, 2]
        u = rx * tex_u[t, 0] + ry * tex_u[t, 1] + rz * tex_u[t, 2]
        v = rx * tex_v[t, 0] + ry * tex_v[t, 1] + rz * tex_v[t, 2]
        iu = int(np.floor(u * res)) % res
        iv = int(np.floor(v * res)) % res
        tv = tex[texture[t], iv, iu]
        lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
        dist2 = lx * lx + ly * ly + lz * lz
        dist = np.sqrt(dist2) + 1e-9
        ndl = (nx * lx + ny * ly + nz * lz) / dist
        if ndl < 0:
            ndl = 0.0
        sh = ambient + 0.75 * ndl * shadow[i] / (1.0 + 0.06 * dist2)
        for k in range(dl.shape[0]):
            d = nx * dl[k, 0] + ny * dl[k, 1] + nz * dl[k, 2]
            if d > 0:
                sh += dw[k] * d
        dn = np.sqrt(dx * dx + dy * dy + dz * dz) + 1e-9
        sh *= 0.82 + 0.18 * (-ndd) / dn
        f = tv * sh
        for ch in range(3):
            val = color[t, ch] * f * 255.0 + 0.5
            if val > 255.0:
                val = 255.0
            out[i, ch] = np.uint8(val)
