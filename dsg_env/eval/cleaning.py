"""Point-cloud cleaning before the node metrics (paper, "Implementation details"): voxel
downsampling and DBSCAN denoising, keeping the largest cluster (:func:`clean_points`), with open3d's
DBSCAN or the equivalent grid DBSCAN of this module (:func:`dbscan_grid`, numba, cached on disk)."""

from __future__ import annotations

import numpy as np

from dsg_env.eval.config import EvalConfig

__all__ = ["clean_points", "dbscan_grid"]


def _grid_dbscan_py(p, keys, start, end, dims, eps2, min_points):  # pragma: no cover - compiled by numba
    """Kernel of :func:`dbscan_grid` over points sorted by cell; returns root-cell labels and core flags."""
    n = p.shape[0]
    C = keys.shape[0]
    s1 = dims[1] * dims[2]
    s2 = dims[2]
    cell_of = np.empty(n, np.int64)
    for c in range(C):
        for a in range(start[c], end[c]):
            cell_of[a] = c
    nbr = np.full((C, 125), -1, np.int32)  # occupied neighbour cells within +-2 (self included)
    for c in range(C):
        m = 0
        for di in range(-2, 3):
            for dj in range(-2, 3):
                for dk in range(-2, 3):
                    nk = keys[c] + di * s1 + dj * s2 + dk
                    idx = np.searchsorted(keys, nk)
                    if idx < C and keys[idx] == nk:
                        nbr[c, m] = idx
                        m += 1
    counts = np.zeros(n, np.int64)
    for c in range(C):
        for t in range(125):
            o = nbr[c, t]
            if o < 0:
                break
            for a in range(start[c], end[c]):
                for b in range(start[o], end[o]):
                    dx = p[a, 0] - p[b, 0]
                    dy = p[a, 1] - p[b, 1]
                    dz = p[a, 2] - p[b, 2]
                    if dx * dx + dy * dy + dz * dz < eps2:
                        counts[a] += 1
    core = counts >= min_points
    has_core = np.zeros(C, np.bool_)
    for a in range(n):
        if core[a]:
            has_core[cell_of[a]] = True
    parent = np.arange(C)
    for c in range(C):
        if not has_core[c]:
            continue
        for t in range(125):
            o = nbr[c, t]
            if o < 0:
                break
            if o <= c or not has_core[o]:
                continue
            rc = c
            while parent[rc] != rc:
                parent[rc] = parent[parent[rc]]
                rc = parent[rc]
            ro = o
            while parent[ro] != ro:
                parent[ro] = parent[parent[ro]]
                ro = parent[ro]
            if rc == ro:
                continue
            found = False
            for a in range(start[c], end[c]):
                if not core[a]:
                    continue
                for b in range(start[o], end[o]):
                    if not core[b]:
                        continue
                    dx = p[a, 0] - p[b, 0]
                    dy = p[a, 1] - p[b, 1]
                    dz = p[a, 2] - p[b, 2]
                    if dx * dx + dy * dy + dz * dz < eps2:
                        found = True
                        break
                if found:
                    break
            if found:
                if rc < ro:
                    parent[ro] = rc
                else:
                    parent[rc] = ro
    labels = np.full(n, -1, np.int64)
    for a in range(n):
        if core[a]:
            r = cell_of[a]
            while parent[r] != r:
                r = parent[r]
            labels[a] = r
    for a in range(n):
        if core[a]:
            continue
        c = cell_of[a]
        best = eps2
        lab = -1
        for t in range(125):
            o = nbr[c, t]
            if o < 0:
                break
            for b in range(start[o], end[o]):
                if not core[b]:
                    continue
                dx = p[a, 0] - p[b, 0]
                dy = p[a, 1] - p[b, 1]
                dz = p[a, 2] - p[b, 2]
                d = dx * dx + dy * dy + dz * dz
                if d < best:
                    best = d
                    lab = labels[b]
        labels[a] = lab
    return labels, core


_GRID_KERNEL = None


def _grid_kernel():
    """The numba-compiled grid DBSCAN kernel (compiled on first use, cached on disk)."""
    global _GRID_KERNEL
    if _GRID_KERNEL is None:
        import numba

        _GRID_KERNEL = numba.njit(cache=True, nogil=True)(_grid_dbscan_py)
    return _GRID_KERNEL


def dbscan_grid(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN labels like open3d's ``cluster_dbscan``, on a uniform grid (numba), much faster at large eps.

    Same definitions as open3d: a point's neighbourhood holds the points at distance ``< eps``
    (itself included); a core point has at least ``min_points`` of them; clusters are the connected
    components of core points (adjacent when closer than ``eps``); a non-core point within ``eps``
    of a core point joins the cluster of its nearest core point (open3d gives such a point to
    whichever cluster reached it first; both agree unless it borders two clusters); the rest is
    noise (-1). Clusters are numbered in the order of their lowest-index core point, as open3d does.

    Args:
        points: ``[N, 3]`` float64.
        eps: neighbourhood radius (> 0).
        min_points: core-point threshold (>= 1).

    Returns:
        ``[N]`` int64 labels, -1 for noise.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    n = len(p)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    side = eps / np.sqrt(3.0) * (1.0 - 1e-9)  # every two points of one cell are closer than eps
    ijk = np.floor((p - p.min(axis=0)) / side).astype(np.int64)
    dims = ijk.max(axis=0) + 5  # room for the +-2 neighbour offsets
    key = ((ijk[:, 0] + 2) * dims[1] + (ijk[:, 1] + 2)) * dims[2] + (ijk[:, 2] + 2)
    order = np.argsort(key, kind="stable")
    keys, start = np.unique(key[order], return_index=True)
    end = np.append(start[1:], n)
    lab_sorted, core_sorted = _grid_kernel()(p[order], keys.astype(np.int64), start.astype(np.int64), end.astype(np.int64),
                                dims.astype(np.int64), float(eps) ** 2, int(min_points))
    labels = np.empty(n, dtype=np.int64)
    labels[order] = lab_sorted
    core = np.empty(n, dtype=bool)
    core[order] = core_sorted
    # renumber clusters by their lowest core point index, the order open3d discovers them in
    valid = labels >= 0
    if not np.any(valid):
        return labels
    roots = np.unique(labels[valid])
    first = np.full(roots.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, labels[core], np.nonzero(core)[0])
    rank = np.empty(roots.max() + 1, dtype=np.int64)
    rank[roots[np.argsort(first[roots], kind="stable")]] = np.arange(len(roots))
    labels[valid] = rank[labels[valid]]
    return labels


def clean_points(points: np.ndarray, config: EvalConfig | None = None) -> np.ndarray:
    """Voxel-downsample then DBSCAN-denoise one object's points, keeping the largest cluster.

    Uses open3d ``PointCloud.voxel_down_sample(voxel_size)`` (each occupied voxel becomes the mean
    of its points) and ``cluster_dbscan(eps, min_points)`` (``config.dbscan_backend="open3d"``, the
    default) or the equivalent grid DBSCAN of this module (``"grid"``: the same clusters, many times
    faster at the paper's eps of 10 voxels; see ``dbscan_grid``). Ties between equally large clusters go
    to the lowest cluster label. When DBSCAN labels every point as noise, ``config.all_noise``
    decides: ``"keep"`` (default, as ConceptGraphs' ``pcd_denoise_dbscan``) returns the downsampled
    points, ``"drop"`` returns an empty array (the object then gets no box).

    Args:
        points: ``[N, 3]`` finite world points (N may be 0).
        config: thresholds; ``EvalConfig()`` when None. ``config.clean=False`` returns the input.

    Returns:
        ``[M, 3]`` float64 points, ``M <= N``.
    """
    cfg = config or EvalConfig()
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points contain NaN or inf")
    if len(p) == 0 or not cfg.clean:
        return p.copy()
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    if cfg.voxel_size > 0:
        pcd = pcd.voxel_down_sample(voxel_size=float(cfg.voxel_size))
    down = np.asarray(pcd.points, dtype=np.float64)
    if cfg.dbscan_backend == "grid":
        labels = dbscan_grid(down, float(cfg.dbscan_eps), int(cfg.dbscan_min_points))
    else:
        labels = np.asarray(pcd.cluster_dbscan(eps=float(cfg.dbscan_eps), min_points=int(cfg.dbscan_min_points)))
    if not np.any(labels >= 0):
        return down if cfg.all_noise == "keep" else np.zeros((0, 3))
    largest = int(np.argmax(np.bincount(labels[labels >= 0])))
    return down[labels == largest]

