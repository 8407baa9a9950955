"""The trajectory planner of Dyn-THOR (:class:`TrajectoryPlanner`): visibility from the grid,
candidate visits, greedy cover, tour, dense path and keyframes, check (steps 1-6 of
:mod:`dsg_env.data.trajectory`)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import open3d as o3d

from dsg_env.data.trajectory.records import KeyPose, Trajectory, TrajectoryConfig, ViewTarget
from dsg_env.geometry import project, yaw_pitch_pose

__all__ = ["TrajectoryPlanner"]


def _wrap(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


class TrajectoryPlanner:
    """Plans a covering trajectory over reachable positions (see :mod:`dsg_env.data.trajectory`).

    Args:
        reachable: ``[N, 3]`` agent base positions (a regular grid of spacing ``grid``).
        grid: grid spacing (m).
        camera_height: camera above the agent base (m).
        K: ``[3, 3]`` intrinsics; width, height: image size.
        scenes: one open3d ``RaycastingScene`` per scene state.
        start: ``[2]`` or ``[3]`` agent start position (the nearest grid position is used).
        config: :class:`TrajectoryConfig`.
    """

    def __init__(self, reachable: np.ndarray, grid: float, camera_height: float, K: np.ndarray, width: int,
                 height: int, scenes: list, start=None, config: TrajectoryConfig | None = None):
        self.config = (config or TrajectoryConfig()).validate()
        self.pos = np.asarray(reachable, np.float64)
        if self.pos.ndim != 2 or self.pos.shape[1] != 3 or len(self.pos) == 0:
            raise ValueError(f"reachable positions must be a non-empty [N, 3] array, got {self.pos.shape}")
        self.grid = float(grid)
        self.cam_h = float(camera_height)
        self.cams = self.pos + np.array([0.0, 0.0, self.cam_h])
        self.K = np.asarray(K, np.float64)
        self.W, self.H = int(width), int(height)
        self.scenes = list(scenes)
        s = self.pos[len(self.pos) // 2, :2] if start is None else np.asarray(start, np.float64)[:2]
        self.start = int(np.argmin(np.linalg.norm(self.pos[:, :2] - s, axis=1)))
        self.graph = self._grid_graph()

    # -- geometry helpers -----------------------------------------------------------------------
    def _grid_graph(self) -> nx.Graph:
        g = nx.Graph()
        g.add_nodes_from(range(len(self.pos)))
        key = {tuple(np.rint(p[:2] / self.grid).astype(int)): i for i, p in enumerate(self.pos)}
        for (a, b), i in key.items():
            for da, db in ((1, 0), (0, 1), (1, 1), (1, -1)):
                j = key.get((a + da, b + db))
                if j is None:
                    continue
                if da and db and ((a + da, b) not in key or (a, b + db) not in key):
                    continue  # no corner cutting
                g.add_edge(i, j, weight=self.grid * (2 ** 0.5 if da and db else 1.0))
        return g

    def _unoccluded(self, state: int, origins: np.ndarray, points: np.ndarray) -> np.ndarray:
        d = points - origins
        dist = np.linalg.norm(d, axis=1)
        dirs = d / np.maximum(dist, 1e-9)[:, None]
        rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
        t = self.scenes[state].cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return t >= dist - (self.config.occlusion_tol + 0.01 * dist)

    def orient(self, cam: np.ndarray, target: np.ndarray) -> tuple[float, float]:
        """Yaw and pitch (degrees) that centre ``target`` from camera position ``cam`` (pitch clipped)."""
        d = np.asarray(target, np.float64) - cam
        yaw = float(np.rad2deg(np.arctan2(d[1], d[0]))) % 360.0
        hor = float(np.rad2deg(np.arctan2(-d[2], np.linalg.norm(d[:2]))))
        lo, hi = self.config.horizon_limits
        return round(yaw, 3), round(float(np.clip(hor, lo, hi)), 3)

    def _frame_yaws(self, yaw: float) -> list[float]:
        f, s = int(self.config.frames_per_visit), float(self.config.sweep_deg)
        offs = [0.0] if f == 1 else list(np.linspace(-s, s, f))
        return [round((yaw + o) % 360.0, 3) for o in offs]

    def _covers(self, T_wc: np.ndarray, pts: np.ndarray, tid: np.ndarray, unocc: np.ndarray, n_t: int) -> np.ndarray:
        """``[n_t]`` bool: targets covered by one frame, given the per-point unoccluded mask."""
        uv, z = project(pts, self.K, T_wc)
        inside = (z > 0.05) & np.isfinite(uv[:, 0]) & (uv[:, 0] >= 0) & (uv[:, 0] < self.W) \
            & (uv[:, 1] >= 0) & (uv[:, 1] < self.H)
        ok = inside & unocc
        cnt = np.bincount(tid[ok], minlength=n_t)
        tot = np.bincount(tid, minlength=n_t)
        frac = cnt / np.maximum(tot, 1)
        ext = np.zeros(n_t)
        if ok.any():  # pixel span per target (tid is sorted, so targets are contiguous runs)
            u, v, t = uv[ok, 0], uv[ok, 1], tid[ok]
            starts = np.concatenate([[0], np.nonzero(np.diff(t))[0] + 1])
            span_u = np.maximum.reduceat(u, starts) - np.minimum.reduceat(u, starts)
            span_v = np.maximum.reduceat(v, starts) - np.minimum.reduceat(v, starts)
            ext[t[starts]] = np.maximum(span_u, span_v)
        return (frac >= self.config.min_point_fraction) & (ext >= self.config.min_extent_px)

    # -- planning -------------------------------------------------------------------------------
    def plan(self, targets: list[ViewTarget], extra_need: dict[str, int] | None = None) -> Trajectory:
        """Plan a trajectory covering ``targets``; ``extra_need`` raises the need of named targets
        (the generator uses it when rendered images saw a place less often than predicted)."""
        cfg = self.config
        names = [t.name for t in targets]
        if len(set(names)) != len(names):
            raise ValueError("target names must be unique")
        for t in targets:
            if t.kind not in ("place", "receptacle", "object"):
                raise ValueError(f"target {t.name!r}: kind must be place/receptacle/object, got {t.kind!r}")
            if np.asarray(t.points).ndim != 2 or np.asarray(t.points).shape[1] != 3 or len(t.points) == 0:
                raise ValueError(f"target {t.name!r}: points must be a non-empty [n, 3] array")
            if any(not 0 <= s < len(self.scenes) for s in t.states):
                raise ValueError(f"target {t.name!r}: states {t.states} must index the {len(self.scenes)} scenes")
        extra = dict(extra_need or {})
        need = np.array([t.need + extra.get(t.name, 0) for t in targets], np.int64)
        traj = None
        for _ in range(max(1, cfg.max_rounds)):
            traj = self._plan_once(targets, need)
            short = [i for i, t in enumerate(targets) if t.kind == "place" and traj.predicted[t.name] < need[i]]
            if not short:
                break
            for i in short:
                need[i] += need[i] - traj.predicted[targets[i].name]
        traj.unmet = [t.name for t in targets if t.kind == "place"
                      and traj.predicted[t.name] < t.need + extra.get(t.name, 0)]
        return traj

    def _visibility(self, targets: list[ViewTarget]):
        cfg = self.config
        lo, hi = cfg.view_distance
        vis, dist = [], []
        for t in targets:
            c = t.center
            d = np.linalg.norm(self.cams[:, :2] - c[None, :2], axis=1)
            m = np.zeros((len(self.cams), len(t.points)), bool)
            near = np.nonzero((d >= lo) & (d <= hi))[0]
            if len(near):
                o = np.repeat(self.cams[near], len(t.points), axis=0)
                p = np.tile(t.points, (len(near), 1))
                ok = np.ones(len(o), bool)
                for s in t.states:
                    ok &= self._unoccluded(s, o, p)
                m[near] = ok.reshape(len(near), len(t.points))
            vis.append(m)
            dist.append(d)
        return vis, dist

    def _plan_once(self, targets: list[ViewTarget], need: np.ndarray) -> Trajectory:
        cfg = self.config
        n_t = len(targets)
        pts = np.concatenate([t.points for t in targets]) if targets else np.zeros((0, 3))
        tid = np.concatenate([np.full(len(t.points), i) for i, t in enumerate(targets)]) if targets \
            else np.zeros(0, np.int64)
        vis, dist = self._visibility(targets)
        vis_all = np.concatenate(vis, axis=1) if targets else np.zeros((len(self.pos), 0), bool)
        # candidate visits: (position, target, yaws, horizon) and the frames' coverage
        cands = []
        for i, t in enumerate(targets):
            frac = vis[i].mean(axis=1)
            score = frac * np.exp(-(((dist[i] - cfg.ideal_distance) / 0.6) ** 2))
            score[frac < cfg.min_point_fraction] = 0.0
            order = np.argsort(-score, kind="stable")[: cfg.candidates_per_target]
            for p in order:
                if score[p] <= 0:
                    break
                yaw, hor = self.orient(self.cams[p], t.center)
                frames = [(y, hor) for y in self._frame_yaws(yaw)]
                cov = np.stack([self._covers(yaw_pitch_pose(self.cams[p], y, h), pts, tid, vis_all[p], n_t)
                                for y, h in frames])
                cands.append((int(p), i, frames, cov))
        K = int(cfg.keyframes)
        budget = K - int(np.ceil(cfg.min_transit_fraction * K))
        if int(need[[i for i, t in enumerate(targets) if t.kind == "place"]].sum() if n_t else 0) > budget:
            budget = K  # places first: the walk may shrink to nothing
        weights = np.array([cfg.weights.get(t.kind, 1.0) for t in targets])
        remaining = need.astype(np.float64).copy()
        chosen, used, rounds = [], 0, 1
        taken = set()
        while cands and used + cfg.frames_per_visit <= budget:
            best, best_gain = -1, 0.0
            for k, (_p, _i, _frames, cov) in enumerate(cands):
                if k in taken:
                    continue
                gain = float((weights * np.minimum(remaining, cov.sum(0))).sum())
                if gain > best_gain + 1e-9:
                    best, best_gain = k, gain
            if best < 0:
                if rounds >= cfg.cover_rounds:
                    break
                rounds += 1  # everything covered: spend the budget on another round of views
                remaining = remaining + need
                continue
            taken.add(best)
            chosen.append(cands[best])
            remaining = np.maximum(0.0, remaining - cands[best][3].sum(0))
            used += len(cands[best][2])
        order = self._tour([c[0] for c in chosen])
        chosen = [chosen[k] for k in order]
        dense, length = self._dense_path(chosen, targets)
        keys = self._select(dense, K, lambda d: self._content(d, targets, pts, tid))
        predicted = self._predict(keys, targets, pts, tid)
        return Trajectory(keyframes=keys, visits=[(c[0], targets[c[1]].name) for c in chosen],
                          predicted={t.name: int(predicted[i]) for i, t in enumerate(targets)},
                          unmet=[], path_length=round(float(length), 4), dense_poses=len(dense))

    def _tour(self, nodes: list[int]) -> list[int]:
        """Visit order (indices into ``nodes``): nearest neighbour from the start, then 2-opt."""
        if not nodes:
            return []
        srcs = sorted(set(nodes) | {self.start})
        dmap = {s: nx.single_source_dijkstra_path_length(self.graph, s, weight="weight") for s in srcs}

        def d(a, b):
            return dmap[a].get(b, 1e6)

        left = list(range(len(nodes)))
        order, cur = [], self.start
        while left:
            k = min(left, key=lambda j: (d(cur, nodes[j]), j))
            order.append(k)
            left.remove(k)
            cur = nodes[k]

        def cost(o):
            seq = [self.start] + [nodes[k] for k in o]
            return sum(d(a, b) for a, b in zip(seq[:-1], seq[1:]))

        improved, best = True, cost(order)
        while improved and len(order) > 2:
            improved = False
            for i in range(len(order) - 1):
                for j in range(i + 1, len(order)):
                    cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                    c = cost(cand)
                    if c < best - 1e-9:
                        order, best, improved = cand, c, True
        return order

    def _turn(self, out: list, xy, yaw0, hor0, yaw1, hor1, kind="turn"):
        """Append in-place turn poses from (yaw0, hor0) towards (yaw1, hor1), excluding the end pose."""
        dy = _wrap(yaw1 - yaw0)
        dh = hor1 - hor0
        n = int(np.ceil(max(abs(dy) / self.config.rotate_step_deg, abs(dh) / self.config.horizon_step_deg) - 1e-9))
        for k in range(1, n):
            f = k / n
            out.append((float(xy[0]), float(xy[1]), round((yaw0 + f * dy) % 360.0, 3), round(hor0 + f * dh, 3),
                        kind, None))

    def _dense_path(self, chosen, targets):
        cfg = self.config
        th = float(cfg.transit_horizon)
        out: list[tuple] = []
        cur = self.start
        first_node = chosen[0][0] if chosen else self.start
        path0 = nx.shortest_path(self.graph, self.start, first_node, weight="weight") if chosen else [self.start]
        if len(path0) > 1:
            d = self.pos[path0[1], :2] - self.pos[path0[0], :2]
            yaw = float(np.rad2deg(np.arctan2(d[1], d[0]))) % 360.0
        elif chosen:
            yaw = chosen[0][2][0][0]
        else:
            yaw = 0.0
        hor = th
        xy = self.pos[cur, :2]
        out.append((float(xy[0]), float(xy[1]), round(yaw, 3), hor, "transit", None))
        length = 0.0
        for p, i, frames, _cov in chosen:
            path = nx.shortest_path(self.graph, cur, p, weight="weight")
            for a, b in zip(path[:-1], path[1:]):
                d = self.pos[b, :2] - self.pos[a, :2]
                hdg = float(np.rad2deg(np.arctan2(d[1], d[0]))) % 360.0
                self._turn(out, self.pos[a, :2], yaw, hor, hdg, th)
                if abs(_wrap(hdg - yaw)) > 1e-6 or abs(hor - th) > 1e-6:
                    out.append((float(self.pos[a, 0]), float(self.pos[a, 1]), round(hdg, 3), th, "turn", None))
                yaw, hor = hdg, th
                out.append((float(self.pos[b, 0]), float(self.pos[b, 1]), round(yaw, 3), hor, "transit", None))
                length += float(np.linalg.norm(d))
            xy = self.pos[p, :2]
            for y, h in frames:
                self._turn(out, xy, yaw, hor, y, h)
                out.append((float(xy[0]), float(xy[1]), y, h, "view", targets[i].name))
                yaw, hor = y, h
            cur = p
        return out, length

    def _content(self, dense: list[tuple], targets, pts, tid) -> np.ndarray:
        """``[len(dense)]`` number of targets each dense pose covers (stage-1 occlusion)."""
        keys = [self._keypose(d) for d in dense]
        one = [ViewTarget(t.name, t.kind, t.points, (0,), t.need) for t in targets]
        return self._predict(keys, one, pts, tid, per_frame=True).sum(axis=1)

    def _select(self, dense: list[tuple], K: int, content=None) -> list[KeyPose]:
        """All view poses plus evenly spaced (by motion) other poses, ``K`` in total, in path order.

        ``content(dense) -> [n]`` counts the targets each pose sees; poses that see none (a blank
        wall while turning) are used only when there are not enough others."""
        cfg = self.config
        dense = list(dense)
        view_idx = [k for k, d in enumerate(dense) if d[4] == "view"]
        R = K - len(view_idx)
        if R < 0:  # more visit frames than keyframes: keep the first K visit frames (the plan was over budget)
            keep = set(view_idx[:K])
            return [self._keypose(d) for k, d in enumerate(dense) if k in keep]

        def motion(a, b):
            return (float(np.hypot(b[0] - a[0], b[1] - a[1])) + cfg.rotation_weight
                    * (np.deg2rad(abs(_wrap(b[2] - a[2]))) + np.deg2rad(abs(b[3] - a[3]))))

        # densify until there are enough non-view poses
        while sum(1 for d in dense if d[4] != "view") < R:
            gaps = [motion(dense[k], dense[k + 1]) for k in range(len(dense) - 1)]
            if not gaps or max(gaps) <= 1e-9:
                # a single pose: repeat it (degenerate room); keeps the keyframe count exact
                dense.append(dense[-1][:4] + ("transit", None))
                continue
            k = int(np.argmax(gaps))
            a, b = dense[k], dense[k + 1]
            mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, round((a[2] + _wrap(b[2] - a[2]) / 2) % 360.0, 3),
                   round((a[3] + b[3]) / 2, 3), "transit", None)
            dense.insert(k + 1, mid)
        s = np.concatenate([[0.0], np.cumsum([motion(dense[k], dense[k + 1]) for k in range(len(dense) - 1)])])
        free = [k for k, d in enumerate(dense) if d[4] != "view"]
        if content is not None and R > 0:
            c = np.asarray(content(dense))
            rich = [k for k in free if c[k] > 0]
            if len(rich) >= R:
                free = rich
        chosen = set()
        if R > 0:
            fs = s[free]
            targets = (np.arange(R) + 0.5) / R * (s[-1] if s[-1] > 0 else 1.0)
            avail = np.ones(len(free), bool)
            for u in targets:
                cand = np.nonzero(avail)[0]
                j = cand[int(np.argmin(np.abs(fs[cand] - u)))]
                avail[j] = False
                chosen.add(free[j])
        keep = chosen | set(k for k, d in enumerate(dense) if d[4] == "view")
        return [self._keypose(d) for k, d in enumerate(dense) if k in keep]

    def _keypose(self, d) -> KeyPose:
        z = float(self.pos[0, 2])
        return KeyPose((round(float(d[0]), 4), round(float(d[1]), 4), z), float(d[2]), float(d[3]), d[4], d[5])

    def _predict(self, keys: list[KeyPose], targets: list[ViewTarget], pts, tid, per_frame: bool = False):
        """Keyframes covering each target ``[n_t]`` (or ``[n_keys, n_t]`` bool with ``per_frame``),
        by ray casting from each keyframe camera."""
        n_t = len(targets)
        counts = np.zeros(n_t, np.int64)
        rows = []
        if not n_t:
            return np.zeros((len(keys), 0), bool) if per_frame else counts
        states = [t.states for t in targets]
        for kp in keys:
            T = kp.T_wc(self.cam_h)
            cam = T[:3, 3]
            uv, z = project(pts, self.K, T)
            inside = (z > 0.05) & np.isfinite(uv[:, 0]) & (uv[:, 0] >= 0) & (uv[:, 0] < self.W) \
                & (uv[:, 1] >= 0) & (uv[:, 1] < self.H)
            unocc = np.zeros(len(pts), bool)
            idx = np.nonzero(inside)[0]
            if len(idx):
                ok = np.ones(len(idx), bool)
                for s in sorted({s for st in states for s in st}):
                    need_s = np.array([s in states[t] for t in tid[idx]])
                    if need_s.any():
                        sub = idx[need_s]
                        r = self._unoccluded(s, np.repeat(cam[None], len(sub), 0), pts[sub])
                        okk = np.ones(len(idx), bool)
                        okk[need_s] = r
                        ok &= okk
                unocc[idx] = ok
            cov = self._covers(T, pts, tid, unocc, n_t)
            counts += cov
            rows.append(cov)
        if per_frame:
            return np.array(rows, bool).reshape(len(keys), n_t)
        return counts
