"""Object association by rendered-mask IoU plus semantic similarity (paper Eqs. 1-3), greedy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dsg_env.mapping.config import AssociationConfig

__all__ = ["associate", "AssociationResult", "mask_iou_matrix", "point_overlap_matrix", "semantic_similarity"]


@dataclass
class AssociationResult:
    """``matches[i]`` is the map object id of detection ``i`` or ``None``; scores for inspection."""

    matches: list[int | None]
    s_geometry: np.ndarray  # [D, M]
    s_semantic: np.ndarray  # [D, M]
    object_ids: list[int]  # the M candidate objects, columns of the score matrices


def mask_iou_matrix(det_masks: np.ndarray, obj_masks: np.ndarray) -> np.ndarray:
    """``[D, H, W]`` x ``[M, H, W]`` bool masks -> ``[D, M]`` IoU (Eq. 1)."""
    if len(det_masks) == 0 or len(obj_masks) == 0:
        return np.zeros((len(det_masks), len(obj_masks)))
    a = det_masks.reshape(len(det_masks), -1).astype(np.float32)
    b = obj_masks.reshape(len(obj_masks), -1).astype(np.float32)
    inter = a @ b.T
    union = a.sum(1)[:, None] + b.sum(1)[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)  # Eq. 1


def point_overlap_matrix(det_points: list[np.ndarray], obj_points: list[np.ndarray], radius: float) -> np.ndarray:
    """ConceptGraphs' geometric similarity: fraction of a detection's 3D points within ``radius`` of an
    object's points (FAISS nearest neighbour), ``[D, M]``."""
    import faiss

    out = np.zeros((len(det_points), len(obj_points)))
    # a pair whose boxes lie farther apart than the radius (with a margin far above float32 rounding)
    # has no point within it: its overlap is 0 without a search (most pairs of a room's objects)
    gap = radius * (1 + 1e-3) + 1e-6
    det_box = [(dp.min(0), dp.max(0)) if len(dp) else None for dp in det_points]
    for j, op in enumerate(obj_points):
        if len(op) == 0:
            continue
        lo, hi = op.min(0) - gap, op.max(0) + gap
        near = [i for i, b in enumerate(det_box) if b is not None and bool((b[0] <= hi).all() and (b[1] >= lo).all())]
        if not near:
            continue
        index = faiss.IndexFlatL2(3)
        index.add(np.ascontiguousarray(op, dtype=np.float32))
        for i in near:
            dp = det_points[i]
            d2, _ = index.search(np.ascontiguousarray(dp, dtype=np.float32), 1)
            out[i, j] = float((d2[:, 0] <= radius * radius).mean())
    return out


def semantic_similarity(det_feats: np.ndarray, obj_feats: np.ndarray) -> np.ndarray:
    """``[D, F]`` x ``[M, F]`` unit features -> ``[D, M]`` in [0, 1] (Eq. 2)."""
    if len(det_feats) == 0 or len(obj_feats) == 0:
        return np.zeros((len(det_feats), len(obj_feats)))
    return det_feats @ obj_feats.T / 2.0 + 0.5  # Eq. 2


def associate(
    det_masks: np.ndarray,
    det_feats: np.ndarray,
    obj_masks: np.ndarray,
    obj_feats: np.ndarray,
    object_ids: list[int],
    config: AssociationConfig,
    s_geometry: np.ndarray | None = None,
) -> AssociationResult:
    """Greedy one-to-one association by descending ``s = s_geometry + s_semantic`` (Eq. 3).

    Args:
        det_masks: ``[D, H, W]`` bool detection masks.
        det_feats: ``[D, F]`` unit detection features.
        obj_masks: ``[M, H, W]`` bool rendered masks of the map objects in the frustum.
        obj_feats: ``[M, F]`` unit map-object features.
        object_ids: the ``M`` map object ids.
        config: thresholds.
        s_geometry: a precomputed ``[D, M]`` geometric similarity replacing the mask IoU (the
            ConceptGraphs baseline passes its 3D point overlap here).
    """
    s_geo = mask_iou_matrix(det_masks, obj_masks) if s_geometry is None else s_geometry
    s_sem = semantic_similarity(det_feats, obj_feats)
    score = s_geo + s_sem  # Eq. 3
    matches: list[int | None] = [None] * len(det_masks)
    if score.size:
        ok = (score >= config.score_threshold) & (s_geo >= config.min_geometry)
        order = np.argsort(-score, axis=None, kind="stable")
        used_d, used_m = set(), set()
        for flat in order:
            d, m = np.unravel_index(flat, score.shape)
            if not ok[d, m]:
                continue
            if d in used_d or m in used_m:
                continue
            matches[d] = object_ids[m]
            used_d.add(d)
            used_m.add(m)
    return AssociationResult(matches, s_geo, s_sem, list(object_ids))
