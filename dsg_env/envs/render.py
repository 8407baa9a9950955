"""``render_mode="rgb_array"`` of the env: the agent's frame beside a top-down map.

The map (numpy + OpenCV drawing, no display): free space light, occupied cells dark, the reachable
grid as dots, the boxes of the graph the agent sees coloured by node state (stable green, appeared
orange, missing red), the graph's edges as thin lines between box centres, the ground-truth target
instances (when the task has a goal) as white rings, the agent as a blue disc with a heading tick
and its trajectory.
"""

from __future__ import annotations

import cv2
import numpy as np

from dsg_env.graph.state import NodeState

__all__ = ["STATE_COLORS", "render_panel", "top_down_map"]

STATE_COLORS = {NodeState.STABLE: (60, 170, 75), NodeState.APPEARED: (245, 150, 40), NodeState.MISSING: (220, 50, 50)}
_SIZE = 256


def top_down_map(env, size: int = _SIZE) -> np.ndarray:
    """``[size, size, 3]`` uint8 top-down map of ``env`` (a reset :class:`DynamicSceneEnv`)."""
    info = env.sim.room_info()
    occ = info.occupancy
    res = float(info.occupancy_resolution)
    ox, oy = (float(v) for v in info.occupancy_origin)
    rows, cols = occ.shape
    scale = (size - 8) / max(rows, cols) / res  # pixels per metre
    img = np.full((size, size, 3), 30, np.uint8)

    def px(xy) -> tuple[int, int]:
        x = 4 + (xy[0] - ox) * scale
        y = size - 4 - (xy[1] - oy) * scale  # world +y up in the image
        return int(round(x)), int(round(y))

    base = np.where(occ[::-1, :, None], np.uint8(70), np.uint8(215)).repeat(3, axis=2)
    h, w = int(round(rows * res * scale)), int(round(cols * res * scale))
    img[size - 4 - h:size - 4, 4:4 + w] = cv2.resize(base, (w, h), interpolation=cv2.INTER_NEAREST)
    for p in env.nav.xy:
        cv2.circle(img, px(p), 1, (170, 170, 190), -1)
    g = env.scene_graph
    centers = {}
    for n in g.nodes():
        if n.box is None:
            continue
        col = STATE_COLORS.get(n.state, (200, 200, 200))
        cv2.rectangle(img, px(n.box.min[:2]), px(n.box.max[:2]), col, 1)
        centers[n.id] = px(n.box.center[:2])
    for s, _, o in g.edges():
        if s in centers and o in centers:
            cv2.line(img, centers[s], centers[o], (120, 120, 220), 1)
    for o in getattr(env, "target_objects", lambda: [])():
        cv2.circle(img, px(o.aabb.center[:2]), 6, (255, 255, 255), 1)
    traj = np.array([t[:2] for t in env.trajectory])
    if len(traj) > 1:
        cv2.polylines(img, [np.array([px(p) for p in traj], np.int32)], False, (90, 140, 255), 1)
    a = env.sim.agent_xy
    yaw = np.deg2rad(env.sim.agent_yaw)
    cv2.circle(img, px(a), 4, (40, 90, 255), -1)
    cv2.line(img, px(a), px(a + 0.4 * np.array([np.cos(yaw), np.sin(yaw)])), (40, 90, 255), 2)
    return img


def render_panel(env, size: int = _SIZE) -> np.ndarray:
    """``[size, 2 size, 3]`` uint8: the current RGB frame (resized) | the top-down map."""
    rgb = cv2.resize(env._frame.rgb, (size, size), interpolation=cv2.INTER_NEAREST)
    return np.concatenate([rgb, top_down_map(env, size)], axis=1)
