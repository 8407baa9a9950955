"""A graph-guided planner for the object-search tasks.

What it knows: the observation (pose, goal index) and ``info["scene_graph"]`` (the graph the env's
``graph_source`` gives it), plus the room's static navigation grid ``env.unwrapped.nav`` (the
furniture does not move; only small objects do). It never reads the simulator's objects.

Policy, each step:

1. **Target**: the live (not ``missing``) nodes of the goal label with a box, minus the rejected
   ones; ``appeared`` nodes first (an object that was just seen somewhere new), then the shortest
   4-connected path to a grid node within ``success_distance`` of its box.
2. **Go**: A* (:meth:`dsg_env.envs.NavGrid.astar`) to that goal set; rotate in 30-degree steps
   to the next node's heading (a multiple of 90, so the agent stays on the grid) and ``MoveAhead``.
   A failed move blocks that grid edge and the plan is redone.
3. **Arrive**: turn to the box centre (nearest 30-degree heading) and pitch to it (-30..60).
   If its own depth shows the box occluded from there (box points projected into the frame lie
   behind the observed depth), that grid node is dropped for this target and the next one tried.
   The planner then waits for ``verify_updates`` graph updates of the env (``graph_every``),
   looking ±30 degrees around the target so the view keeps it; if the node is still in the graph
   it ``Stop``s, otherwise (removed, marked missing) it is rejected and the search goes on.
   With ``verify_depth`` the planner also looks with its own depth first: when the frame shows the
   box's region unoccluded and empty (no observed surface inside the box above its base, only the
   support under it or what lies behind it), the node is an old place of a moved object (a ghost)
   and it is rejected without waiting for the graph.
4. **Explore** (no target node): visit the nearest unvisited exploration viewpoint (farthest-point
   cover of the grid at ``explore_spacing``) and turn a full circle there, until the graph shows a
   target; when all are visited, start over.
"""

from __future__ import annotations

import numpy as np

from dsg_env.envs.dynamic_scene import ACTIONS
from dsg_env.geometry import intrinsics_from_fov, project, yaw_pitch_pose
from dsg_env.graph.state import NodeState

__all__ = ["GraphPlannerAgent"]

MOVE, LEFT, RIGHT, UP, DOWN, STOP = (ACTIONS.index(a) for a in
                                     ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Stop"))


def _angle_diff(a: float, b: float) -> float:
    """Signed smallest difference ``a - b`` in degrees, in (-180, 180]."""
    d = (a - b + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


class GraphPlannerAgent:
    """Plan to the goal node of the current graph, verify it on arrival, explore otherwise.

    Args:
        env: the (possibly wrapped) object-search env; its ``unwrapped.nav`` is the static grid.
        success_distance: stop within this distance (m) of the target box (the task's 1.0 m,
            less a margin).
        verify_updates: graph updates to wait for on arrival before trusting the node (0: stop
            at once).
        explore_spacing: exploration viewpoints cover the grid at this radius (m).
        nav_horizon: camera pitch while walking (degrees, positive down).
        visibility_distance: AI2-THOR's visibility distance (m) of the success rule.
        prefer_appeared: go to ``appeared`` nodes (newly seen where they were not) before
            ``stable`` ones, nearest first within each group.
        verify_depth: on arrival, reject a node whose box the agent's depth shows empty
            (:meth:`_occupied`). Measured reason: the planner's failures on the live ``dsg`` graph were
            mostly stops at ghosts, old places of moved flat or small objects (a plate, a bread, a cup)
            that change detection kept after the agent looked at them (Eq. 14's lambda* 0.34-0.70 at an
            80x60 map; their depth evidence under its threshold).
    """

    def __init__(self, env, success_distance: float = 0.9, verify_updates: int = 1, explore_spacing: float = 1.5,
                 nav_horizon: float = 30.0, visibility_distance: float = 1.5, prefer_appeared: bool = True,
                 verify_depth: bool = True):
        self.env = env
        self.success_distance = float(success_distance)
        self.verify_updates = int(verify_updates)
        self.explore_spacing = float(explore_spacing)
        self.nav_horizon = float(nav_horizon)
        self.visibility_distance = float(visibility_distance)
        self.prefer_appeared = bool(prefer_appeared)
        self.verify_depth = bool(verify_depth)

    # -- episode state -----------------------------------------------------------------------
    def reset(self, obs=None, info=None) -> None:
        base = self.env.unwrapped
        self.nav = base.nav
        self.graph_every = int(base.config.graph_every)
        self.rejected_ids: set[str] = set()
        self.rejected_pos: list[np.ndarray] = []
        self.blocked: set[tuple[int, int]] = set()
        self.bad_cells: dict[str, set[int]] = {}
        c = base.config
        self.K = intrinsics_from_fov(int(c.width), int(c.height), float(c.fov))
        self.visited_views: set[int] = set()
        self.views = self.nav.cover(self.explore_spacing)
        self.spin_left = 0
        self.target: str | None = None
        self.target_center: np.ndarray | None = None
        self.arrived_updates = 0
        self.wiggle_left = True
        self.last_node: int | None = None
        self.last_action: int | None = None

    # -- helpers -----------------------------------------------------------------------------
    @staticmethod
    def _pose(obs):
        p = np.asarray(obs["pose"], np.float64)
        return p[:2], float(np.rad2deg(np.arctan2(p[4], p[3])) % 360.0), float(np.rad2deg(p[5])), float(p[2])

    def _turn_to(self, yaw: float, want: float) -> int | None:
        d = _angle_diff(want, yaw)
        if abs(d) < 15.0:
            return None
        return LEFT if d > 0 else RIGHT

    def _pitch_to(self, horizon: float, want: float) -> int | None:
        if abs(want - horizon) < 15.0:
            return None
        return DOWN if want > horizon else UP

    def _walk(self, node: int, yaw: float, horizon: float, goals) -> int | None:
        """One action along the A* path to ``goals``; None when already there or no path."""
        path = self.nav.astar(node, goals, self.blocked)
        if path is None or len(path) == 1:
            return None
        nxt = path[1]
        dxy = self.nav.xy[nxt] - self.nav.xy[node]
        want = float(np.rad2deg(np.arctan2(dxy[1], dxy[0])) % 360.0)
        a = self._turn_to(yaw, want)
        if a is not None:
            return a
        a = self._pitch_to(horizon, self.nav_horizon)
        if a is not None:
            return a
        self._pending_edge = (node, nxt)
        return MOVE

    def _goal_cells(self, box, cam_z: float) -> np.ndarray:
        """Grid nodes within ``success_distance`` of the box footprint and, from the camera height,
        within AI2-THOR's visibility distance of the box centre (the "visible" rule)."""
        goals = self.nav.nodes_near_boxes([box], self.success_distance)
        if len(goals) == 0:
            return goals
        c = box.center
        d = np.sqrt(np.sum((self.nav.xy[goals] - c[:2]) ** 2, axis=1) + (cam_z - c[2]) ** 2)
        return goals[d <= self.visibility_distance + 0.5 * float(np.max(box.size)) - 0.05]

    def _candidates(self, graph, label: str):
        out = []
        for n in graph.nodes(label=label):
            if n.state == NodeState.MISSING or n.box is None or n.id in self.rejected_ids:
                continue
            c = n.box.center
            if any(np.linalg.norm(c - p) < 0.3 for p in self.rejected_pos):
                continue
            out.append(n)
        return out

    def _reject(self, node) -> None:
        self.rejected_ids.add(node.id)
        if node.box is not None:
            self.rejected_pos.append(node.box.center.copy())
        self.target = None
        self.arrived_updates = 0

    # -- policy ------------------------------------------------------------------------------
    def act(self, obs, info) -> int:
        if not hasattr(self, "nav") or self.nav is not self.env.unwrapped.nav:
            self.reset(obs, info)
        xy, yaw, horizon, cam_z = self._pose(obs)
        node = self.nav.nearest(xy)
        if self.last_action == MOVE and not info.get("last_action_success", True):
            self.blocked.add(getattr(self, "_pending_edge", (node, node)))
        graph = info["scene_graph"]
        label = self.env.unwrapped.categories[int(obs["goal"])]
        cands = self._candidates(graph, label)
        if self.target is not None and self.target not in {n.id for n in cands}:
            # the graph dropped the target or marked it missing: never go back there
            self.rejected_ids.add(self.target)
            if self.target_center is not None:
                self.rejected_pos.append(self.target_center)
            self.target, self.arrived_updates = None, 0
        # choose the target with the shortest path
        best, best_goals, best_d = None, None, (True, np.inf)
        for n in cands:
            goals = self._goal_cells(n.box, cam_z)
            bad = self.bad_cells.get(n.id)
            if bad:
                goals = np.array([g for g in goals.tolist() if g not in bad], np.int64)
            if len(goals) == 0:
                continue
            dist = self.nav.distances_to(goals, diagonal=False)[node]
            if not np.isfinite(dist):
                continue
            if n.id == self.target:
                dist -= 1e-6  # keep the current target on ties
            d = (self.prefer_appeared and n.state != NodeState.APPEARED, dist)
            if d < best_d:
                best, best_goals, best_d = n, goals, d
        if best is None:
            for n in cands:  # unreachable targets: never try them again
                self._reject(n)
            self.target = None
            a = self._explore(node, yaw, horizon)
        else:
            if best.id != self.target:
                self.target, self.arrived_updates = best.id, 0
            self.target_center = best.box.center.copy()
            a = self._approach(best, best_goals, node, xy, yaw, horizon, cam_z, obs, info)
        self.last_action = a
        return a

    def _approach(self, n, goals, node, xy, yaw, horizon, cam_z, obs, info) -> int:
        if node not in set(goals.tolist()):
            self.arrived_updates = 0
            a = self._walk(node, yaw, horizon, goals)
            if a is not None:
                return a
            self._reject(n)  # no path
            return self._explore(node, yaw, horizon)
        c = n.box.center
        bearing = float(np.rad2deg(np.arctan2(c[1] - xy[1], c[0] - xy[0])) % 360.0)
        want_yaw = round(bearing / 30.0) * 30.0
        dist = float(np.linalg.norm(c[:2] - xy))
        pitch = float(np.rad2deg(np.arctan2(cam_z - c[2], max(dist, 1e-3))))
        want_pitch = float(np.clip(round(pitch / 30.0) * 30.0, -30.0, 60.0))
        step = int(info.get("step", 0))
        if step > 0 and step % self.graph_every == 0 and self._facing(yaw, want_yaw, horizon, want_pitch, tol=45.0):
            self.arrived_updates += 1  # the graph now includes a frame that shows the target's place
        a = self._pitch_to(horizon, want_pitch)
        if a is not None:
            return a
        a = self._turn_to(yaw, want_yaw)
        if a is None and not self._sees(obs, n.box):
            # occluded from here (inside a low shelf, behind furniture): try another position
            self.bad_cells.setdefault(n.id, set()).add(int(node))
            self.arrived_updates = 0
            rest = np.array([g for g in goals.tolist() if g not in self.bad_cells[n.id]], np.int64)
            a = self._walk(node, yaw, horizon, rest) if len(rest) else None
            if a is None:
                self._reject(n)
                return self._explore(node, yaw, horizon)
            return a
        if a is None and self.verify_depth and self._occupied(obs, n.box) is False:
            self._reject(n)  # its place is in view and empty: a ghost of a moved object
            return self._explore(node, yaw, horizon)
        if self.arrived_updates >= self.verify_updates:
            return a if a is not None else STOP
        # wait for a graph update while keeping the target in view: 0, +30, 0, -30, 0, ...
        if a is not None:
            return a
        self.wiggle_left = not self.wiggle_left
        return RIGHT if self.wiggle_left else LEFT

    def _sees(self, obs, box, tol: float = 0.15) -> bool:
        """Whether the agent's own depth shows part of ``box`` unoccluded (box corners and centre
        projected into the frame, compared with the observed depth)."""
        p = np.asarray(obs["pose"], np.float64)
        yaw, pitch = np.rad2deg(np.arctan2(p[4], p[3])), np.rad2deg(p[5])
        T = yaw_pitch_pose(p[:3], yaw, pitch)
        pts = np.concatenate([box.corners(), box.center[None]], axis=0)
        pts = 0.8 * pts + 0.2 * box.center  # pull the corners in a little
        uv, z = project(pts, self.K, T)
        depth = np.asarray(obs["depth"])[..., 0]
        H, W = depth.shape
        for (u, v), d in zip(uv, z):
            if d <= 0.05 or not (0 <= u < W and 0 <= v < H):
                continue
            seen = depth[int(v), int(u)]
            if seen <= 0 or seen >= d - tol:
                return True
        return False

    def _occupied(self, obs, box, min_pixels: int = 8, min_points: int = 3, min_share: float = 0.1,
                  empty_share: float = 0.05, xy_margin: float = 0.03, base: float = 0.02,
                  tol: float = 0.03) -> bool | None:
        """Whether the agent's own depth shows a surface inside ``box`` (something is there).

        Each pixel whose ray passes through the box (widened by ``xy_margin``) and whose observed
        surface is not nearer than the ray's entry into it (an occluder says nothing) is judged; its
        observed point is inside when it lies in the widened box, above ``base`` over its floor (or
        40% of its height when that is less: the support surface under an object does not count).
        True: at least ``min_points`` and ``min_share`` of the judged pixels are inside. False: the
        region is in view and empty, under ``empty_share`` of them inside (the rays end on the
        support, go through, or graze a neighbour). None: the box is not fully in the frame, fewer
        than ``min_pixels`` rays reach it, or the evidence is in between (a glimpse of an object
        behind others).
        """
        p = np.asarray(obs["pose"], np.float64)
        T = yaw_pitch_pose(p[:3], np.rad2deg(np.arctan2(p[4], p[3])), np.rad2deg(p[5]))
        depth = np.asarray(obs["depth"])[..., 0]
        H, W = depth.shape
        uv, z = project(box.corners(), self.K, T)
        if bool((z <= 0.05).any()):
            return None
        (c0, r0), (c1, r1) = np.floor(uv.min(axis=0)).astype(int), np.ceil(uv.max(axis=0)).astype(int)
        if c0 < 0 or r0 < 0 or c1 > W or r1 > H:
            return None  # partly out of the frame: its missing part could be what is there
        rr, cc = np.mgrid[r0:r1, c0:c1].reshape(2, -1)
        # rays in world coordinates, scaled to unit camera depth: t along them is the planar depth
        rays = np.linalg.solve(self.K, np.stack([cc + 0.5, rr + 0.5, np.ones(len(rr))])).T @ T[:3, :3].T
        lo = box.min - np.array([xy_margin, xy_margin, 0.0])
        hi = box.max + np.array([xy_margin, xy_margin, xy_margin])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - T[:3, 3]) / rays, (hi - T[:3, 3]) / rays
        t_in = np.nanmax(np.minimum(t1, t2), axis=1)
        t_out = np.nanmin(np.maximum(t1, t2), axis=1)
        d = depth[rr, cc]
        judged = (t_out > np.maximum(t_in, 0.0)) & (d > 0) & (d >= t_in - tol)
        if int(judged.sum()) < min_pixels:
            return None
        pts = T[:3, 3] + rays * d[:, None]
        lo[2] = box.min[2] + min(base, 0.4 * float(box.size[2]))
        inside = judged & np.all((pts >= lo) & (pts <= hi), axis=1)
        n, share = int(inside.sum()), float(inside.sum() / judged.sum())
        if n >= min_points and share >= min_share:
            return True
        return False if share < empty_share else None

    @staticmethod
    def _facing(yaw, want_yaw, horizon, want_pitch, tol: float = 15.0) -> bool:
        return abs(_angle_diff(yaw, want_yaw)) < tol and abs(horizon - want_pitch) < 15.0

    def _explore(self, node: int, yaw: float, horizon: float) -> int:
        if self.spin_left > 0:
            self.spin_left -= 1
            return LEFT
        a = self._pitch_to(horizon, self.nav_horizon)
        if a is not None:
            return a
        unvisited = [v for v in self.views if v not in self.visited_views]
        if not unvisited:
            self.visited_views.clear()
            unvisited = list(self.views)
        if node in unvisited:
            self.visited_views.add(node)
            self.spin_left = 11  # 12 x 30 degrees
            return LEFT
        a = self._walk(node, yaw, horizon, unvisited)
        if a is None:  # no path to any of them: mark and turn
            self.visited_views.update(unvisited)
            return LEFT
        return a
