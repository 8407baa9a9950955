"""A map object: the bookkeeping beside its Gaussians (label votes, feature, observations, best view)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from dsg_env.graph.state import NodeState
from dsg_env.mapping.support import Support

__all__ = ["BestView", "MapObject"]


@dataclass
class BestView:
    """The observation where the object covered the largest image area (for visual descriptions)."""

    keyframe: int
    area: int
    rgb: np.ndarray  # [H, W, 3] uint8 of that keyframe
    mask: np.ndarray  # [H, W] bool of this object in it
    labels_image: np.ndarray  # [H, W] int32 map-object ids of that keyframe's associated detections


@dataclass
class MapObject:
    """One object of the semantic Gaussian map.

    Attributes:
        obj_id: positive integer shared by the object's Gaussians.
        feature: ``[F]`` unit semantic feature, the running mean of Eq. 4 (renormalised).
        n_obs: observations associated so far (``n_{g_j}`` of Eq. 4).
        label_votes: label -> summed detection score; ``label`` is the top vote.
        first_seen / last_seen: keyframe indices.
        stage_created: index of the stage (pass) in which the object was first mapped.
        state: ``stable`` / ``appeared`` / ``missing`` (set by change detection).
    """

    obj_id: int
    feature: np.ndarray
    n_obs: int = 1
    label_votes: Counter = field(default_factory=Counter)
    first_seen: int = 0
    last_seen: int = 0
    stage_created: int = 0
    state: NodeState = NodeState.STABLE
    best_view: BestView | None = None
    source_ids: Counter = field(default_factory=Counter)  # GT ids of oracle detections (debugging only)
    # (stage, keyframe index) of every keyframe a detection was associated to it: two objects seen in the
    # same keyframe were two detections, so two objects (MergeConfig.distinct_codetected)
    seen_in: set = field(default_factory=set)
    # (stage, keyframe index) of every optimal-view check at which the refined map no longer rendered it
    # (OptimalViewConfig.vanished_fraction)
    vanished_in: set = field(default_factory=set)
    cloud: np.ndarray | None = None  # accumulated detection points (ConceptGraphs-style association only)
    support: Support | None = None  # back-projected points of the associated detections (mapping.support)

    @property
    def label(self) -> str:
        return self.label_votes.most_common(1)[0][0] if self.label_votes else "object"

    def observe(self, feature: np.ndarray, label: str, score: float, keyframe: int) -> None:
        """Fold one associated detection in: Eq. 4 for the feature, a vote for the label."""
        f = (self.n_obs * self.feature + feature) / (self.n_obs + 1)  # Eq. 4
        n = float(np.linalg.norm(f))
        self.feature = (f / n if n > 0 else f).astype(np.float32)
        self.n_obs += 1
        self.label_votes[label] += float(score)
        self.last_seen = max(self.last_seen, keyframe)

    def to_dict(self) -> dict:
        return {
            "obj_id": self.obj_id, "feature": self.feature.tolist(), "n_obs": self.n_obs,
            "label_votes": dict(self.label_votes), "first_seen": self.first_seen, "last_seen": self.last_seen,
            "stage_created": self.stage_created, "state": self.state, "source_ids": dict(self.source_ids),
            "seen_in": sorted([int(a), int(b)] for a, b in self.seen_in),
            "vanished_in": sorted([int(a), int(b)] for a, b in self.vanished_in),
        }

    @classmethod
    def from_dict(cls, d: dict) -> MapObject:
        return cls(
            obj_id=int(d["obj_id"]), feature=np.asarray(d["feature"], dtype=np.float32), n_obs=int(d["n_obs"]),
            label_votes=Counter(d.get("label_votes", {})), first_seen=int(d["first_seen"]),
            last_seen=int(d["last_seen"]), stage_created=int(d.get("stage_created", 0)),
            state=NodeState.parse(d.get("state", NodeState.STABLE)), source_ids=Counter(d.get("source_ids", {})),
            seen_in={(int(a), int(b)) for a, b in d.get("seen_in", ())},
            vanished_in={(int(a), int(b)) for a, b in d.get("vanished_in", ())},
        )
