"""Configuration of the semantic Gaussian map (association, seeding, optimisation, pruning)."""

from __future__ import annotations

from dataclasses import dataclass, field

from dsg_env import config as _config

__all__ = ["ASSOCIATION_MODES", "AssociationConfig", "MapConfig", "MergeConfig", "OptimConfig", "PruneConfig",
           "SeedingConfig"]

ASSOCIATION_MODES = ("mask", "points")


@dataclass
class AssociationConfig:
    """Object association of the paper's Section "Object Representation and Association".

    ``s = s_geometry + s_semantic`` (Eq. 3) lies in ``[0, 2]``. A detection is matched to the
    best-scoring free map object when ``s >= score_threshold`` and the rendered-mask IoU is at least
    ``min_geometry`` (without the geometric floor, two far-apart mugs would merge on semantics alone).
    The paper gives no value for the threshold; 1.3 means "same category and an IoU of 0.3", while
    unrelated categories (s_semantic ~0.55-0.7 with MiniLM text features) need an IoU above ~0.65, so
    an object that took another's place does not merge into it.
    """

    score_threshold: float = 1.3
    min_geometry: float = 0.15
    mode: str = "mask"  # "mask": rendered-mask IoU (DSG, Eq. 1); "points": 3D point overlap (ConceptGraphs)
    point_radius: float = 0.025  # ConceptGraphs: a point overlaps when within 2.5 cm
    rendered_mask_threshold: float = 0.5  # a pixel belongs to an object's rendered mask above this weight

    def validate(self) -> AssociationConfig:
        _config.check_range(self, "score_threshold", 0.0, 2.0)  # Eq. 3: s = s_geometry + s_semantic in [0, 2]
        _config.check_range(self, "min_geometry", 0.0, 1.0)  # an IoU (Eq. 1)
        _config.check_range(self, "rendered_mask_threshold", 0.0, 1.0)
        _config.check_range(self, "point_radius", 0.0)
        if self.mode not in ASSOCIATION_MODES:
            raise ValueError(f"mode must be one of {ASSOCIATION_MODES}, got {self.mode!r}")
        return self


@dataclass
class SeedingConfig:
    """New Gaussians from masked depth (back-projection of every ``stride``-th pixel)."""

    object_stride: int = 2
    background_stride: int = 4
    # masks under this fraction of the image (96 px at 160x120) seed at stride 1: a 30-px apple gets ~30
    # Gaussians, not ~8, and its rendered mask reaches the change-detection size guard. 0.02 densified the
    # 180-px kettle too, whose Gaussians the revisit then re-painted with the counter (lambda 0.28 -> 0.47).
    small_object_fraction: float = 0.005
    scale_factor: float = 0.7  # isotropic scale = factor * stride * depth / fx (one pixel footprint)
    # < 1: seed discs facing the camera, this fraction as thick along the viewing ray. Isotropic background
    # seeds at stride 4 are ~0.2 m blobs that fog a later view from close by: every detection's mask IoU fell to
    # 0 and a whole frame's objects were created again (kitchen: 75 map objects for 40; 0.2 gives 44).
    thickness: float = 0.2
    init_opacity: float = 0.9
    min_depth: float = 0.1
    max_depth: float = 8.0
    unmapped_alpha: float = 0.5  # pixels whose rendered alpha is below this are "unmapped" and get seeds


@dataclass
class OptimConfig:
    """Per-keyframe optimisation of the current window (paper: optimise, then render)."""

    iterations: int = 10
    window: int = 3  # the new keyframe + (window - 1) earlier keyframes that overlap it
    # on a revisit, draw the earlier keyframes from this stage only (Dyn-THOR small, oracle: relocated culled
    # 7 -> 8 of 10, but 3 stable fragments culled instead of 0; left off)
    window_current_stage: bool = False
    lr_means: float = 1e-3
    lr_colors: float = 2.5e-2
    lr_opacity: float = 5e-2
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    w_ssim: float = 0.2  # colour loss = (1 - w) L1 + w (1 - SSIM), as 3DGS
    w_depth: float = 0.5
    w_semantic: float = 0.5  # L1 between rendered object channels and the keyframe's object masks
    max_objects_per_render: int = 24  # object channels rendered at once (the rest share "other")
    # revisits: an earlier-stage object in view that the keyframe did not detect gets a semantic channel with
    # target zero (negative evidence), so a moved object's Gaussians fade instead of being re-painted
    absent_objects: bool = True
    absent_min_in_frustum: float = 0.5  # ... when this fraction of their Gaussians is in the frustum
    # metres (None: every pixel): the absent channel skips pixels observed nearer than the object's own surface by more
    # than this (hidden, not gone). Off, measured on t40 (seeds 40:48 --seed 13, stride 2, change_trace.py --erasure):
    # >= 50% occluded where the erasing fit supervised them for 1 of 3 stable culls (oracle), 0 of 9 (oracle-noisy);
    # at 0.1, F1 / MRR / stable culls 81.4 / 4.8 / 3 of 171 unchanged (oracle), 51.8 / 9.5 / 9 -> 51.4 / 9.5 / 9 (noisy)
    absent_occlusion_margin: float | None = None
    # fit only the Gaussians some window keyframe draws (the rest get zero gradients: the same result up to
    # float32 rounding, see SemanticGaussianMap.optimize); False fits the whole store
    cull_undrawn: bool = True


@dataclass
class PruneConfig:
    min_opacity: float = 0.02
    max_scale: float = 0.3  # metres; larger Gaussians smear across objects
    every: int = 1  # prune after every k-th keyframe


@dataclass
class MergeConfig:
    """Merging duplicate fragments (:mod:`dsg_env.mapping.merge`; ConceptGraphs' merge step, not in the DSG paper).

    Measured reason: on Dyn-THOR small (oracle perception, 160x120) duplicates of matched objects were
    the largest class of false positives once node boxes came from their supports (12 of 21 for DSG).
    """

    enabled: bool = True
    overlap: float = 0.5  # fraction of the smaller support's points near the other support
    semantic: float = 0.8  # feature cosine similarity
    # metres; ConceptGraphs uses 2.5 cm at 640x480, but at 160x120 a pixel spans ~3 cm at 2 m, so two views of
    # one surface sample points up to a pixel apart
    radius: float = 0.05
    every: int = 1  # keyframes between merge passes
    # never merge two objects that were each associated a detection of the same keyframe (association gave
    # them two detections): off, measured neutral. Adjacent instances of one category (two stove burners, two
    # remotes 14 cm apart) are merged into one box on the full test split, both lost; with the veto, DSG's
    # F1 on splits nobody tuned on: full-preset seeds 24:28 --seed 31 87.9 -> 87.7 (1 object recovered, 2
    # more mislocated fragments), small 40:48 --seed 13 82.3 -> 82.1 (two co-located chairs), small 130:138
    # --seed 29 83.1 -> 83.1, oracle-noisy 40:48 51.8 -> 51.7 (stride 2)
    distinct_codetected: bool = False

    def validate(self) -> MergeConfig:
        _config.check_range(self, "overlap", 0.0, 1.0)
        _config.check_range(self, "semantic", -1.0, 1.0)  # a cosine similarity
        _config.check_range(self, "radius", 0.0)
        return self


@dataclass
class MapConfig:
    """Everything the semantic Gaussian map needs; defaults from the paper where it gives them."""

    width: int = 160
    height: int = 120
    device: str = "cpu"
    backend: str = "auto"  # rasterizer backend: auto | torch | cpu | gsplat
    max_pose_jump: float = 6.0  # metres between consecutive keyframes of a stage before a frame is rejected
    # What a node's points (its box, relations, evaluation) are: "support" = the back-projected depth of the
    # detections associated to the object, voxel-downsampled (a departure from the paper, measured: on Dyn-THOR
    # small with oracle perception the boxes of the Gaussian means were under half the object's volume for 23 of
    # 30 lost objects -- the means of a stride-2 seeding at 160x120 are sparse and DBSCAN keeps a fragment);
    # "gaussians" = the opaque Gaussian means, as the paper's GPU map at 640x480.
    node_points: str = "support"
    support_voxel: float = 0.01  # metres; the evaluation's own voxel size (0.01 m)
    # multi-view votes (mapping.support): once an object has support_vote_after observations, its node points are
    # the support voxels that support_min_votes detections touched on a support_vote_voxel grid (1 = no votes).
    # Off by default, measured on tuning seeds 20 and 22 (base seed 1): 2 votes raise node F1 with oracle-noisy
    # masks (0.512 -> 0.537, 0.678 -> 0.712) but lower it with clean masks (0.800 -> 0.775): a part of an object
    # seen in one view only is dropped with the bleed
    support_vote_voxel: float = 0.03
    support_min_votes: int = 1
    support_vote_after: int = 3
    association: AssociationConfig = field(default_factory=AssociationConfig)
    seeding: SeedingConfig = field(default_factory=SeedingConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    prune: PruneConfig = field(default_factory=PruneConfig)
    merge: MergeConfig = field(default_factory=MergeConfig)
    seed: int | None = None  # the window's keyframe draws (None: a DSG sets it from DSGConfig.seed; alone: 0)

    def to_dict(self) -> dict:
        return _config.to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MapConfig:
        return _config.from_dict(cls, d)
