"""Current-view comparison: SSIM between the optimised map's render and the observation (Eqs. 5-6)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from dsg_env.change.config import CurrentViewConfig
from dsg_env.change.states import UNCERTAIN, NodeState
from dsg_env.mapping.render import MapRender
from dsg_env.splat.ssim import ssim

__all__ = ["classify", "current_view_check", "depth_evidence", "masked_rgb_ssim", "ViewCheck"]


@dataclass
class ViewCheck:
    """The verdict on one object from one view. ``state`` is None when a guard skipped it."""

    obj_id: int
    score: float | None
    state: NodeState | str | None  # a NodeState (stable / missing), UNCERTAIN, or None
    reason: str
    mask_pixels: int = 0
    behind: float | None = None  # fraction of the mask's valid pixels observed behind the rendered depth
    vacated: float | None = None  # fraction of the reference footprint observed behind the object's own surface


def classify(lam: float, cfg: CurrentViewConfig) -> NodeState | str:
    """Eq. 6: Stable if lambda >= tau_high, Missing if lambda <= tau_low, else Uncertain."""
    if lam >= cfg.tau_high:
        return NodeState.STABLE
    if lam <= cfg.tau_low:
        return NodeState.MISSING
    return UNCERTAIN


def masked_rgb_ssim(a: torch.Tensor, b: torch.Tensor, mask: np.ndarray | torch.Tensor) -> float:
    """``1/3 sum_c SSIM(a^(c), b^(c))`` over the mask pixels (Eq. 5 and Eq. 14)."""
    m = torch.as_tensor(mask, dtype=torch.bool, device=a.device)
    return float(ssim(a.float(), b.float(), mask=m))  # mean over RGB of the masked per-channel SSIM


def _depth_fractions(m: np.ndarray, depth: np.ndarray, rdepth: np.ndarray,
                     cfg: CurrentViewConfig) -> tuple[float, float | None]:
    """Fractions of the mask's valid pixels whose observed depth lies nearer than the rendered one by
    ``occlusion_margin`` (occluded) and behind it by ``vacated_margin`` (None without valid pixels)."""
    valid = m & (depth > 0)
    if not valid.any():
        return 0.0, None
    d, r = depth[valid], rdepth[valid]
    return float((d < r - cfg.occlusion_margin).mean()), float((d > r + cfg.vacated_margin).mean())


def depth_evidence(own: MapRender, footprint: np.ndarray, depth: np.ndarray, cfg: CurrentViewConfig,
                   extent: np.ndarray | None = None) -> float | None:
    """Fraction of an object's footprint where the observed surface lies behind the object's own surface.

    ``own`` renders only the object's Gaussians (nothing in front of or behind it), so its expected depth is
    the object's own surface, not a blend with the background that an erased or faint object leaves in the
    full render. Judged on the footprint pixels (``footprint``: where the reference map shows the object)
    with valid observed depth and an own opacity >= ``vacated_core`` (the object's body, not the blurred rim
    of its Gaussians). A pixel is behind when the observed depth exceeds the own depth by more than
    ``vacated_margin`` plus ``extent`` there (the opacity-weighted largest scale of the object's Gaussians:
    a blob of that size renders the surface up to that much in front of where it is, e.g. a flat object
    seen at a grazing angle). A vacated place shows the surface that was behind the object; an object
    still in place matches its own depth; an occluder is nearer. None when fewer than
    ``vacated_min_pixels`` pixels can be judged.
    """
    alpha = own.alpha.detach().cpu().numpy()
    valid = footprint & (depth > 0) & (alpha >= cfg.vacated_core)
    if int(valid.sum()) < cfg.vacated_min_pixels:
        return None
    r = own.expected_depth.detach().cpu().numpy()[valid]
    margin = cfg.vacated_margin + (0.0 if extent is None else extent[valid])
    return float((depth[valid] > r + margin).mean())


def current_view_check(
    render: MapRender,
    rgb: np.ndarray,
    depth: np.ndarray,
    in_frustum: dict[int, float],
    matched: set[int],
    cfg: CurrentViewConfig,
    reference_pixels: dict[int, int] | None = None,
    evidence: Callable[[int], float | None] | None = None,
) -> dict[int, ViewCheck]:
    """Judge every object of ``render`` against the observation.

    Args:
        render: the map rendered at the frame's pose with one channel per candidate object.
        rgb: ``[H, W, 3]`` uint8 observation at the render's size.
        depth: ``[H, W]`` observed depth (0 invalid).
        in_frustum: object id -> fraction of its Gaussians inside the frustum.
        matched: ids associated with a detection in this frame.
        cfg: thresholds and guards.
        reference_pixels: object id -> its mask size rendered from the historical map at this view. An
            object whose optimised render has shrunk below the size guard while the historical one is
            large enough was erased by optimising against this frame: it is Uncertain (the optimal
            view compares the two maps), not skipped.
        evidence: object id -> :func:`depth_evidence` of the object at this view (the fraction of its
            footprint observed behind its own surface), or None; asked only for unmatched objects that
            reach a verdict.
    """
    H, W = depth.shape
    if cfg.vacated_fraction is None:
        evidence = None  # Eq. 5-6 alone: no verdict reads the depth evidence
    obs = torch.as_tensor(rgb, dtype=torch.float32) / 255.0
    masks = render.object_masks(cfg.mask_threshold)
    rdepth = render.expected_depth.detach().cpu().numpy()
    out: dict[int, ViewCheck] = {}
    for k, oid in enumerate(render.object_ids):
        m = masks[k]
        n = int(m.sum())
        if in_frustum.get(oid, 0.0) < cfg.min_in_frustum:
            out[oid] = ViewCheck(oid, None, None, f"only {in_frustum.get(oid, 0.0):.0%} in frustum", n)
            continue
        if n < cfg.min_mask_fraction * H * W:
            ref = (reference_pixels or {}).get(oid, 0)
            if ref >= cfg.min_mask_fraction * H * W and n < cfg.vanished_fraction * ref and oid not in matched:
                vac = evidence(oid) if evidence is not None else None
                if cfg.vacated_fraction is not None and vac is not None and vac > cfg.vacated_fraction:
                    out[oid] = ViewCheck(oid, None, NodeState.MISSING, f"vacated: vanished from the optimised render "
                                         f"({n} px, historically {ref} px), observed surface behind its own on "
                                         f"{vac:.0%} of its footprint", n, None, vac)
                    continue
                out[oid] = ViewCheck(oid, None, UNCERTAIN, f"vanished from the optimised render ({n} px, "
                                     f"historically {ref} px)", n, None, vac)
            else:
                _, behind = _depth_fractions(m, depth, rdepth, cfg)
                vac = evidence(oid) if evidence is not None and oid not in matched else None
                out[oid] = ViewCheck(oid, None, None, f"rendered mask too small ({n} px)", n, behind, vac)
            continue
        if cfg.trust_matched and oid in matched:
            out[oid] = ViewCheck(oid, None, NodeState.STABLE, "associated with a detection in this frame", n)
            continue
        nearer, behind = _depth_fractions(m, depth, rdepth, cfg)
        if nearer > cfg.max_occluded:
            out[oid] = ViewCheck(oid, None, None, f"occluded on {nearer:.0%} of its mask", n)
            continue
        lam = masked_rgb_ssim(render.rgb.detach(), obs, m)  # Eq. 5
        state = classify(lam, cfg)  # Eq. 6
        vac = evidence(oid) if evidence is not None and state == UNCERTAIN else None
        if state == UNCERTAIN and cfg.vacated_fraction is not None and vac is not None and vac > cfg.vacated_fraction:
            out[oid] = ViewCheck(oid, lam, NodeState.MISSING, f"vacated: uncertain, observed surface behind its own "
                                 f"on {vac:.0%} of its footprint", n, behind, vac)
            continue
        out[oid] = ViewCheck(oid, lam, state, "current view", n, behind, vac)
    return out
