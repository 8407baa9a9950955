"""Current-view comparison: SSIM between the optimised map's render and the observation (Eqs. 5-6)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dsg_env.change.config import CurrentViewConfig
from dsg_env.change.states import UNCERTAIN, NodeState
from dsg_env.mapping.render import MapRender
from dsg_env.splat.ssim import ssim

__all__ = ["classify", "current_view_check", "masked_rgb_ssim", "ViewCheck"]


@dataclass
class ViewCheck:
    """The verdict on one object from one view. ``state`` is None when a guard skipped it."""

    obj_id: int
    score: float | None
    state: NodeState | str | None  # a NodeState (stable / missing), UNCERTAIN, or None
    reason: str
    mask_pixels: int = 0
    behind: float | None = None  # fraction of the mask's valid pixels observed behind the rendered depth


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


def current_view_check(
    render: MapRender,
    rgb: np.ndarray,
    depth: np.ndarray,
    in_frustum: dict[int, float],
    matched: set[int],
    cfg: CurrentViewConfig,
    reference_pixels: dict[int, int] | None = None,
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
    """
    H, W = depth.shape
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
                out[oid] = ViewCheck(oid, None, UNCERTAIN, f"vanished from the optimised render ({n} px, "
                                     f"historically {ref} px)", n)
            else:
                _, behind = _depth_fractions(m, depth, rdepth, cfg)
                out[oid] = ViewCheck(oid, None, None, f"rendered mask too small ({n} px)", n, behind)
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
        if (state == UNCERTAIN and cfg.vacated_fraction is not None and behind is not None
                and behind > cfg.vacated_fraction):
            out[oid] = ViewCheck(oid, lam, NodeState.MISSING, f"vacated: uncertain, observed surface behind it on "
                                 f"{behind:.0%} of its mask", n, behind)
            continue
        out[oid] = ViewCheck(oid, lam, state, "current view", n, behind)
    return out
