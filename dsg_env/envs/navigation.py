"""The reachable grid of a room: shortest paths for SPL and A* plans for agents.

The built-in simulator's reachable positions lie on a regular grid (``grid_size`` 0.25 m, points at
``(j + 1) g, (i + 1) g``). :class:`NavGrid` indexes them, links 4-neighbours (the moves an agent
facing 0/90/180/270 degrees makes with ``MoveAhead``) and, for the geodesic lower bound of SPL,
8-neighbours without corner cutting (a diagonal step needs both orthogonal neighbours free).
Positions off the grid (after 30-degree turns and moves) snap to the nearest grid node.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from dsg_env.geometry import AABB

__all__ = ["NavGrid", "box_distance_xy"]

_N4 = ((0, 1), (1, 0), (0, -1), (-1, 0))
_DIAG = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def box_distance_xy(xy: np.ndarray, box: AABB) -> np.ndarray:
    """Horizontal distance (m) from points ``[..., 2]`` to the footprint rectangle of ``box`` (0 inside)."""
    xy = np.asarray(xy, dtype=np.float64)
    d = np.maximum(np.maximum(box.min[:2] - xy, xy - box.max[:2]), 0.0)
    return np.linalg.norm(d, axis=-1)


class NavGrid:
    """Reachable grid positions with 4- and 8-connected shortest paths.

    Args:
        positions: ``[N, 2]`` or ``[N, 3]`` reachable world positions on a regular grid.
        grid_size: spacing of the grid (m).

    Raises:
        ValueError: no positions, or positions that are not on a ``grid_size`` lattice.
    """

    def __init__(self, positions: np.ndarray, grid_size: float):
        p = np.asarray(positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] < 2:
            raise ValueError(f"positions must be a non-empty [N, 2|3] array, got shape {p.shape}")
        if grid_size <= 0:
            raise ValueError(f"grid_size must be positive, got {grid_size}")
        self.g = float(grid_size)
        self.xy = p[:, :2].copy()
        ij = np.round(self.xy[:, ::-1] / self.g).astype(np.int64)  # (row from y, col from x)
        if np.abs(ij * self.g - self.xy[:, ::-1]).max() > 1e-6:
            raise ValueError(f"positions are not on a {self.g} m grid")
        self.ij = ij
        self.index = {(int(a), int(b)): k for k, (a, b) in enumerate(ij)}
        n = len(ij)
        rows4, cols4, rows8, cols8, w8 = [], [], [], [], []
        for k, (a, b) in enumerate(ij):
            for da, db in _N4:
                m = self.index.get((int(a + da), int(b + db)))
                if m is not None:
                    rows4.append(k)
                    cols4.append(m)
                    rows8.append(k)
                    cols8.append(m)
                    w8.append(self.g)
            for da, db in _DIAG:
                m = self.index.get((int(a + da), int(b + db)))
                if m is not None and (int(a + da), int(b)) in self.index and (int(a), int(b + db)) in self.index:
                    rows8.append(k)
                    cols8.append(m)
                    w8.append(self.g * np.sqrt(2.0))
        self._nearest_memo: tuple = (None, -1)  # (last query xy, its node)
        self.neighbors4: list[list[int]] = [[] for _ in range(n)]
        for r, c in zip(rows4, cols4):
            self.neighbors4[r].append(c)
        self.adj4 = sparse.csr_matrix((np.full(len(rows4), self.g), (rows4, cols4)), shape=(n, n))
        self.adj8 = sparse.csr_matrix((np.asarray(w8, np.float64), (rows8, cols8)), shape=(n, n))

    def __len__(self) -> int:
        return len(self.xy)

    def nearest(self, xy) -> int:
        """Index of the grid node nearest to world ``xy`` ``[2]``."""
        q = (float(xy[0]), float(xy[1]))
        if q == self._nearest_memo[0]:  # a step asks for the agent's node several times (~0.1 ms each)
            return self._nearest_memo[1]
        d = np.linalg.norm(self.xy - np.asarray(q, dtype=np.float64), axis=1)
        k = int(np.argmin(d))
        self._nearest_memo = (q, k)
        return k

    def nodes_near_boxes(self, boxes: Iterable[AABB], radius: float) -> np.ndarray:
        """Indices of grid nodes within ``radius`` (horizontal) of any of ``boxes``."""
        ok = np.zeros(len(self), bool)
        for b in boxes:
            ok |= box_distance_xy(self.xy, b) <= radius + 1e-9
        return np.nonzero(ok)[0]

    def cover(self, spacing: float, start: int = 0) -> list[int]:
        """Farthest-point cover: node indices, from ``start``, such that every node lies within
        ``spacing`` (m, straight line) of one of them (the exploration viewpoints of the planner and
        of the object-search tasks' ``explore_path`` cue)."""
        chosen = [int(start)]
        d = np.linalg.norm(self.xy - self.xy[int(start)], axis=1)
        while d.max() > spacing:
            k = int(np.argmax(d))
            chosen.append(k)
            d = np.minimum(d, np.linalg.norm(self.xy - self.xy[k], axis=1))
        return chosen

    def distances_to(self, goals: Iterable[int], diagonal: bool = True) -> np.ndarray:
        """``[N]`` shortest path length (m) from every node to the nearest goal node (inf if none)."""
        goals = np.unique(np.asarray(list(goals), dtype=np.int64))
        if goals.size == 0:
            return np.full(len(self), np.inf)
        adj = self.adj8 if diagonal else self.adj4
        return np.asarray(dijkstra(adj, directed=False, indices=goals, min_only=True), dtype=np.float64)

    def astar(self, start: int, goals: Iterable[int], blocked: set[tuple[int, int]] | None = None) -> list[int] | None:
        """4-connected A* from ``start`` to the nearest of ``goals`` (node indices, start first).

        Args:
            start: start node index.
            goals: goal node indices.
            blocked: directed edges ``(a, b)`` to avoid (moves that failed).

        Returns:
            The node path, or None when no goal is reachable.
        """
        goal_set = {int(x) for x in goals}
        if not goal_set:
            return None
        if start in goal_set:
            return [int(start)]
        gxy = self.xy[sorted(goal_set)]
        blocked = blocked or set()

        def h(k: int) -> float:  # Manhattan distance to the nearest goal: admissible on the 4-grid
            return float(np.min(np.abs(gxy - self.xy[k]).sum(axis=1)))

        came: dict[int, int] = {}
        cost = {int(start): 0.0}
        heap = [(h(start), 0.0, int(start))]
        while heap:
            _, c, k = heapq.heappop(heap)
            if k in goal_set:
                path = [k]
                while path[-1] != start:
                    path.append(came[path[-1]])
                return path[::-1]
            if c > cost.get(k, np.inf):
                continue
            for m in self.neighbors4[k]:
                if (k, m) in blocked:
                    continue
                nc = c + self.g
                if nc < cost.get(m, np.inf) - 1e-12:
                    cost[m] = nc
                    came[m] = k
                    heapq.heappush(heap, (nc + h(m), nc, m))
        return None
