"""The semantic 3D Gaussian map: one Gaussian set per object, association, optimisation, persistence."""

from dsg_env.mapping.config import AssociationConfig, MapConfig, OptimConfig, PruneConfig, SeedingConfig
from dsg_env.mapping.gaussians import BACKGROUND_ID, GaussianStore
from dsg_env.mapping.semantic_map import IntegrateReport, Keyframe, ObjectInfo, SemanticGaussianMap

__all__ = [
    "BACKGROUND_ID", "AssociationConfig", "GaussianStore", "IntegrateReport", "Keyframe", "MapConfig",
    "ObjectInfo", "OptimConfig", "PruneConfig", "SeedingConfig", "SemanticGaussianMap",
]
