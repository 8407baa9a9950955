"""Evaluation settings with the paper's defaults ("Implementation details", Experiments section).

- voxel size 0.01 m, DBSCAN radius 0.1 m, minimum 10 points: the cleaning every method's object
  point clouds get before evaluation;
- IoU threshold 0.3 and label (text-embedding) similarity threshold 0.75: a Hungarian match is
  kept only when it passes both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dsg_env import config as _config

__all__ = ["ALL_NOISE_POLICIES", "DBSCAN_BACKENDS", "EvalConfig", "NODE_AGGREGATIONS"]

#: What :func:`dsg_env.eval.nodes.clean_points` does when DBSCAN labels every point as noise.
ALL_NOISE_POLICIES: tuple[str, ...] = ("keep", "drop")
#: DBSCAN implementations: open3d's ``cluster_dbscan`` or the equivalent numba grid version of ``eval.nodes``.
DBSCAN_BACKENDS: tuple[str, ...] = ("open3d", "grid")
#: How per-scene node metrics are pooled: ``macro`` = mean of per-scene rates, ``micro`` = rates of summed counts.
NODE_AGGREGATIONS: tuple[str, ...] = ("macro", "micro")


@dataclass(frozen=True)
class EvalConfig:
    """Thresholds and cleaning parameters of the node and edge metrics.

    Attributes:
        voxel_size: voxel edge in metres for ``open3d`` ``voxel_down_sample`` (paper: 0.01 m; 0 skips it).
        dbscan_eps: DBSCAN neighbourhood radius in metres (paper: 0.1 m).
        dbscan_min_points: DBSCAN minimum neighbourhood size of a core point (paper: 10).
        iou_threshold: minimum 3D box IoU of a kept match (paper: 0.3).
        label_sim_threshold: minimum label similarity of a kept match (paper: 0.75).
        clean: run voxel + DBSCAN cleaning on predicted point clouds (the paper always does).
        all_noise: ``"keep"`` keeps the voxel-downsampled points when DBSCAN finds no cluster
            (ConceptGraphs' ``pcd_denoise_dbscan`` does the same), ``"drop"`` empties the object,
            so it gets no box and is left out of the predictions.
        dbscan_backend: ``"open3d"`` (``cluster_dbscan``, the paper's tool) or ``"grid"`` (the same
            clustering on a uniform grid with numba; much faster for large objects).
        node_aggregation: ``"macro"`` (mean over scenes of per-scene P/R/F1/MRR; the paper's
            Table I has F1 below the harmonic mean of its P and R on every row, which only a
            per-scene mean produces) or ``"micro"`` (rates of counts summed over scenes).
        match_inverse_predicates: a fine edge match also accepts the inverse predicate with
            subject and object swapped (``a above b`` == ``b below a``; vocabulary ``INVERSE``).
    """

    voxel_size: float = 0.01
    dbscan_eps: float = 0.1
    dbscan_min_points: int = 10
    iou_threshold: float = 0.3
    label_sim_threshold: float = 0.75
    clean: bool = True
    all_noise: str = "keep"
    dbscan_backend: str = "open3d"
    node_aggregation: str = "macro"
    match_inverse_predicates: bool = True

    def __post_init__(self):
        v = self.voxel_size
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"EvalConfig.voxel_size must be a finite number >= 0 (0 = no downsampling), got {v!r}")
        v = self.dbscan_eps
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"EvalConfig.dbscan_eps must be a finite number > 0, got {v!r}")
        if not (isinstance(self.dbscan_min_points, int) and self.dbscan_min_points >= 1):
            raise ValueError(f"EvalConfig.dbscan_min_points must be an int >= 1, got {self.dbscan_min_points!r}")
        for name in ("iou_threshold", "label_sim_threshold"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"EvalConfig.{name} must be in [0, 1], got {v!r}")
        if self.all_noise not in ALL_NOISE_POLICIES:
            raise ValueError(f"EvalConfig.all_noise must be one of {ALL_NOISE_POLICIES}, got {self.all_noise!r}")
        if self.dbscan_backend not in DBSCAN_BACKENDS:
            raise ValueError(
                f"EvalConfig.dbscan_backend must be one of {DBSCAN_BACKENDS}, got {self.dbscan_backend!r}"
            )
        if self.node_aggregation not in NODE_AGGREGATIONS:
            raise ValueError(
                f"EvalConfig.node_aggregation must be one of {NODE_AGGREGATIONS}, got {self.node_aggregation!r}"
            )

    def to_dict(self) -> dict:
        """Plain dict for ``results.json``."""
        return _config.to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> EvalConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        return _config.from_dict(cls, d)
