"""A node's support: the back-projected depth of the detections associated to it, with multi-view votes.

Every associated detection adds its masked depth (back-projected to world points) to the object's
support, voxel-downsampled on a grid anchored at the origin (``MapConfig.support_voxel``). Each
detection also casts one vote for every coarse voxel (``MapConfig.support_vote_voxel``) it touches.
A mask that bleeds over the object's boundary (a dilated or noisy detection) puts points on the
table under a cup or the wall behind it; the bleed changes from view to view, the object does not.
So once an object has ``MapConfig.support_vote_after`` observations, its node points are the support
voxels that at least ``MapConfig.support_min_votes`` detections touched (all of them while fewer
than a DBSCAN-sized set would remain). Measured on two tuning sequences (seeds 20 and 22, base
seed 1) with the oracle-noisy preset: node F1 0.512 -> 0.537 and 0.678 -> 0.712; with clean
oracle masks 0.800 -> 0.775 (a part seen in one view only goes with the bleed), so it is off by
default (``MapConfig.support_min_votes = 1``).

The map (:mod:`dsg_env.mapping.semantic_map`) and the ``oracle-map`` ceiling use this one rule.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dsg_env.geometry import Frame, backproject, voxel_downsample, voxel_keys
from dsg_env.mapping.config import MapConfig

__all__ = ["Support", "detection_points"]

_MIN_POINTS = 10  # fewer kept points than this: the votes are not trusted (the evaluation's DBSCAN minimum)


def detection_points(f: Frame, mask: np.ndarray, config: MapConfig) -> np.ndarray:
    """A detection's masked depth in the seeding depth range, back-projected to world points."""
    s = config.seeding
    return backproject(f.depth, f.K, f.T_wc, mask=mask & (f.depth >= s.min_depth) & (f.depth <= s.max_depth))


@dataclass
class Support:
    """Points (``[P, 3]`` voxel means) and coarse-voxel votes (sorted keys, counts) of one object."""

    voxel: float = 0.01
    vote_voxel: float = 0.03
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vote_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    vote_counts: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.points)

    def _vote(self, keys: np.ndarray, counts: np.ndarray) -> None:
        k = np.concatenate([self.vote_keys, keys])
        c = np.concatenate([self.vote_counts, counts])
        self.vote_keys, inv = np.unique(k, return_inverse=True)
        self.vote_counts = np.bincount(inv.reshape(-1), weights=c, minlength=len(self.vote_keys)).astype(np.int64)

    def add(self, pts: np.ndarray) -> None:
        """One detection's points: grow the support, one vote per coarse voxel it touches."""
        if len(pts) == 0:
            return
        self.points = voxel_downsample(np.concatenate([self.points, pts]), self.voxel)
        keys = np.unique(voxel_keys(pts, self.vote_voxel))
        self._vote(keys, np.ones(len(keys), np.int64))

    def absorb(self, other: Support) -> None:
        """Merge another object's support into this one (votes add up)."""
        if len(other.points):
            self.points = voxel_downsample(np.concatenate([self.points, other.points]), self.voxel)
        self._vote(other.vote_keys, other.vote_counts)

    def votes(self) -> np.ndarray:
        """Votes of each support point's coarse voxel."""
        if len(self.points) == 0:
            return np.zeros(0, np.int64)
        keys = voxel_keys(self.points, self.vote_voxel)
        idx = np.clip(np.searchsorted(self.vote_keys, keys), 0, max(0, len(self.vote_keys) - 1))
        hit = len(self.vote_keys) > 0
        return np.where(hit & (self.vote_keys[idx] == keys), self.vote_counts[idx], 0) if hit \
            else np.zeros(len(keys), np.int64)

    @classmethod
    def for_map(cls, config: MapConfig) -> Support:
        return cls(config.support_voxel, config.support_vote_voxel)

    def node_points(self, min_votes: int, vote_after: int = 1, n_views: int | None = None) -> np.ndarray:
        """The points the node is evaluated and reasoned on: voxels with ``min_votes`` votes once the object
        has ``vote_after`` views (``n_views``; None: always), every voxel before (see the module)."""
        if n_views is not None and n_views < vote_after:
            min_votes = 1
        if min_votes <= 1 or len(self.points) == 0:
            return self.points
        keep = self.votes() >= min_votes
        return self.points[keep] if int(keep.sum()) >= _MIN_POINTS else self.points
