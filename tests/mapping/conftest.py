"""A tiny ray-cast scene (textured floor + two boxes) for mapping tests, independent of the simulator."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from dsg_env.geometry import Frame, intrinsics_from_fov, yaw_pitch_pose
from dsg_env.perception.detection import Detection, mask_to_box

W, H = 96, 72


class BoxScene:
    def __init__(self):
        self.boxes = {1: ([1.8, -0.5, 0.0], [0.4, 0.4, 0.4], (230, 50, 30)),
                      2: ([1.8, 0.35, 0.0], [0.3, 0.3, 0.5], (40, 90, 220))}
        self.build()

    def build(self):
        self.sc = o3d.t.geometry.RaycastingScene()
        floor = o3d.geometry.TriangleMesh.create_box(6, 6, 0.01)
        floor.translate([-1, -3, -0.01])
        self.gid = {self.sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(floor)): 0}
        for k, (lo, size, _) in self.boxes.items():
            b = o3d.geometry.TriangleMesh.create_box(*size)
            b.translate(lo)
            self.gid[self.sc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(b))] = k

    def move(self, k, lo):
        size, col = self.boxes[k][1], self.boxes[k][2]
        self.boxes[k] = (lo, size, col)
        self.build()

    def render(self, T, index=0, K=None):
        K = intrinsics_from_fov(W, H, 90) if K is None else K
        u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
        dw = d @ T[:3, :3].T
        o = np.broadcast_to(T[:3, 3], dw.shape)
        ans = self.sc.cast_rays(o3d.core.Tensor(np.concatenate([o, dw], -1).astype(np.float32)))
        t = ans["t_hit"].numpy()
        g = ans["geometry_ids"].numpy()
        hit = np.isfinite(t)
        depth = np.where(hit, t, 0).astype(np.float32)
        p = o + dw * depth[..., None]
        tex = np.sin(p[..., 0] * 37) * np.cos(p[..., 1] * 41) * 0.25 + np.sin(p[..., 2] * 53) * 0.15 + 0.6
        rgb = np.zeros((H, W, 3))
        inst = np.zeros((H, W), np.int32)
        for gi, k in self.gid.items():
            sel = hit & (g == gi)
            col = np.array((150, 120, 90) if k == 0 else self.boxes[k][2]) / 255.0
            rgb[sel] = col * tex[sel][:, None]
            inst[sel] = k
        ids = {k: f"Box{k}|+00.00|+00.00|+00.00" for k in self.boxes}
        return Frame(np.clip(rgb * 255, 0, 255).astype(np.uint8), depth, K, T, index, inst, ids)


def feature(label: str) -> np.ndarray:
    rng = np.random.default_rng(abs(hash(label)) % 2**32)
    f = rng.normal(size=16).astype(np.float32)
    return f / np.linalg.norm(f)


def detections(frame: Frame, labels=None) -> list[Detection]:
    labels = labels or {1: "Box", 2: "Bin"}
    out = []
    for k, lab in labels.items():
        m = frame.instance == k
        if m.sum() >= 10:
            out.append(Detection(mask_to_box(m), m, lab, 0.9, feature(lab), source_id=frame.instance_ids[k]))
    return out


def poses(n=5):
    return [yaw_pitch_pose([0.0, -0.2 + 0.1 * i, 1.0], yaw_deg=4 * i - 8, pitch_deg=25) for i in range(n)]


@pytest.fixture
def box_scene():
    return BoxScene()
