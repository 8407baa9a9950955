"""DSG's dual-view decision: current-view SSIM after optimisation, then the optimal viewpoint (Eq. 14)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from dsg_env.change.config import ChangeConfig
from dsg_env.change.current_view import ViewCheck, current_view_check, depth_evidence, masked_rgb_ssim
from dsg_env.change.states import UNCERTAIN, NodeState
from dsg_env.change.viewpoint_search import ViewpointResult, render_mask_of, search_viewpoint
from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.mapping.render import render_gaussians
from dsg_env.mapping.semantic_map import SemanticGaussianMap

__all__ = ["ChangeReport", "current_view_stage", "dual_view_update", "optimal_view_stage"]


@dataclass
class ChangeReport:
    """Change-detection outcome of one keyframe."""

    keyframe: int
    checks: dict[int, ViewCheck] = field(default_factory=dict)
    optimal: dict[int, float] = field(default_factory=dict)  # uncertain object -> lambda* (Eq. 14)
    occluded: dict[int, float] = field(default_factory=dict)  # share of its mask newly covered at (R*, t*), if any
    retained: dict[int, float] = field(default_factory=dict)  # share of its historical mask the current map keeps at (R*, t*)
    viewpoint: ViewpointResult | None = None
    missing: list[int] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)


def current_view_stage(m: SemanticGaussianMap, kf_index: int, matched: set[int], cfg: ChangeConfig,
                       skip: set[int] | frozenset = frozenset(),
                       historical: GaussianStore | None = None) -> dict[int, ViewCheck]:
    """Render the map at the keyframe and judge every visible object by Eqs. 5-6."""
    kf = m.keyframes[kf_index]
    W, H = m.config.width, m.config.height
    vis = [o for o in m.visible_objects(kf.K, kf.T_wc, W, H) if o not in skip]
    if not vis:
        return {}
    r = m.render(kf.K, kf.T_wc, W, H, object_ids=vis)
    frac = {o: m.in_frustum_fraction(o, kf.K, kf.T_wc, W, H) for o in vis}
    ref = None
    # the depth evidence's reference: where the historical map had the object (the optimised map when there
    # is none, the single-view ablation): its visible footprint and the object's own rendered surface
    ref_store, footprints = m.store, dict(zip(vis, r.object_masks(cfg.current.mask_threshold), strict=True))
    if historical is not None:
        in_hist = [o for o in vis if bool((historical.obj_ids == o).any())]
        ref_store, footprints = historical, {}
        if in_hist:
            rh = m.render(kf.K, kf.T_wc, W, H, object_ids=in_hist, store=historical)
            footprints = dict(zip(in_hist, rh.object_masks(cfg.current.mask_threshold), strict=True))
            ref = {o: int(x.sum()) for o, x in footprints.items()}

    def evidence(oid: int) -> float | None:
        if oid not in footprints or not footprints[oid].any():
            return None
        sel = ref_store.obj_ids == oid
        with torch.no_grad():  # the object alone; its colour channel carries each Gaussian's largest scale
            own = render_gaussians(ref_store, kf.K, W, H, T_wc=kf.T_wc, subset=sel, backend=m.config.backend,
                                   colors=ref_store.scales.max(dim=1).values[:, None].expand(-1, 3))
        a = own.alpha.cpu().numpy()
        extent = np.where(a > 1e-3, own.rgb[..., 0].cpu().numpy() / np.maximum(a, 1e-3), 0.0)
        return depth_evidence(own, footprints[oid], kf.depth, cfg.current, extent)

    return current_view_check(r, kf.rgb, kf.depth, frac, matched, cfg.current, reference_pixels=ref,
                              evidence=evidence)


def optimal_view_stage(m: SemanticGaussianMap, historical: GaussianStore, uncertain: list[int], kf_index: int,
                       cfg: ChangeConfig, floor_z: float = 0.0, seconds: dict[str, float] | None = None,
                       occluded: dict[int, float] | None = None,
                       retained: dict[int, float] | None = None) -> tuple[dict[int, float], ViewpointResult | None]:
    """Search (R*, t*) for the uncertain objects, then compare historical vs current renders (Eq. 14).

    ``seconds`` (optional) receives the time of the viewpoint search, the refinement and the re-render;
    ``occluded`` (optional) the objects the current map has something new in front of at (R*, t*), with the
    share of the mask it covers (``OptimalViewConfig.max_new_occluded``: compared without those pixels, or not
    at all above that share); ``retained`` (optional) the share of each object's historical mask at (R*, t*)
    that the refined current map still renders as the object (``OptimalViewConfig.vanished_fraction``).
    """
    kf = m.keyframes[kf_index]
    W, H = m.config.width, m.config.height
    present = [o for o in uncertain if bool((historical.obj_ids == o).any())]
    if not present:
        return {o: float("nan") for o in uncertain}, None
    sec = seconds if seconds is not None else {}
    t0 = time.perf_counter()
    vp = search_viewpoint(historical, present, kf.K, W, H, kf.T_wc, cfg.optimal, floor_z, m.config.backend)
    t1 = time.perf_counter()
    sec["viewpoint_search"] = t1 - t0
    if cfg.optimal.refine_iterations > 0:  # the current map catches up with the new frame on these objects
        f = cfg.optimal.refine_lr_scale
        m.optimize(cfg.optimal.refine_iterations, keyframes=[kf], only=present,
                   lr_scale={"opacity_logits": f, "color_logits": f})
    t2 = time.perf_counter()
    sec["refine"] = t2 - t1
    before = m.render(kf.K, vp.T_wc, W, H, store=historical)
    after = m.render(kf.K, vp.T_wc, W, H)
    out = {}
    guard = cfg.optimal.max_new_occluded
    if guard is not None or retained is not None:
        d_before, d_after = before.expected_depth.cpu().numpy(), after.expected_depth.cpu().numpy()
        a_after = after.alpha.cpu().numpy()
    for o in present:
        mask = render_mask_of(historical, o, kf.K, W, H, vp.T_wc, m.config.backend)
        if not mask.any():
            out[o] = float("nan")
            continue
        if guard is not None or retained is not None:
            # the current map nearer than the historical one: something new stands in front of the object there.
            # Eq. 14 compares the object where both maps can show it; mostly covered, it is not compared at all
            new = mask & (a_after > 0.5) & (d_after < d_before - cfg.current.occlusion_margin)
        if retained is not None:  # where nothing new covers it, how much of the object the refined map still shows
            judged = mask & ~new  # (the refinement prunes nothing: every object in ``present`` is still mapped)
            if judged.any():
                now = render_mask_of(m.store, o, kf.K, W, H, vp.T_wc, m.config.backend)
                retained[o] = float((now & judged).sum() / judged.sum())
        if guard is not None:
            share = float(new.sum() / mask.sum())
            if share > 0 and occluded is not None:
                occluded[o] = share
            if share > guard:
                out[o] = float("nan")
                continue
            mask = mask & ~new
        out[o] = masked_rgb_ssim(before.rgb, after.rgb, mask)  # Eq. 14
    sec["rerender"] = time.perf_counter() - t2
    return out, vp


def _vanished_again(m: SemanticGaussianMap, obj_id: int, keyframe: int, cfg: ChangeConfig) -> bool:
    """Record that the refined map no longer renders the object at this keyframe's optimal view; True once that
    happened at ``vanished_checks`` keyframes of this stage and no detection of this stage was associated with
    it (``OptimalViewConfig.vanished_fraction``)."""
    ob = m.objects_by_id.get(obj_id)
    if ob is None:
        return False
    ob.vanished_in.add((m.stage, int(keyframe)))
    if any(stage == m.stage for stage, _ in ob.seen_in):
        return False  # detected during this revisit: a detector saw it, the erasure is the map's
    return sum(stage == m.stage for stage, _ in ob.vanished_in) >= cfg.optimal.vanished_checks


def dual_view_update(m: SemanticGaussianMap, historical: GaussianStore | None, matched: set[int],
                     cfg: ChangeConfig, use_optimal_view: bool = True, remove: bool = True,
                     skip: set[int] | frozenset = frozenset(), floor_z: float = 0.0) -> ChangeReport:
    """Change detection for the newest keyframe of an already optimised map; removes Missing objects.

    ``use_optimal_view=False`` is the paper's single-view ablation (Uncertain counts as Stable);
    ``remove=False`` the "w/o Remove Object" ablation (states are recorded, nothing is culled).
    """
    kfi = len(m.keyframes) - 1
    rep = ChangeReport(keyframe=m.keyframes[kfi].index)
    t0 = time.perf_counter()
    rep.checks = current_view_stage(m, kfi, matched, cfg, skip, historical if use_optimal_view else None)
    rep.seconds["current_view"] = time.perf_counter() - t0
    missing = [o for o, c in rep.checks.items() if c.state == NodeState.MISSING]
    uncertain = [o for o, c in rep.checks.items() if c.state == UNCERTAIN]
    vanished: set[int] = set()
    if uncertain and use_optimal_view and historical is not None:
        t1 = time.perf_counter()
        vanish = cfg.optimal.vanished_fraction
        rep.optimal, rep.viewpoint = optimal_view_stage(m, historical, uncertain, kfi, cfg, floor_z, rep.seconds,
                                                        rep.occluded, rep.retained if vanish is not None else None)
        rep.seconds["optimal_view"] = time.perf_counter() - t1
        for o, lam in rep.optimal.items():
            if np.isfinite(lam) and lam < cfg.current.tau_low:  # Eq. 14 below tau_low: Missing
                missing.append(o)
            elif vanish is not None and rep.retained.get(o, 1.0) < vanish and _vanished_again(m, o, rep.keyframe, cfg):
                missing.append(o)  # departure: the refined current map no longer renders it (OptimalViewConfig)
                vanished.add(o)
    for o in missing:
        if o in m.objects_by_id:
            why = ("missing (dual-view: vanished from the refined map)" if o in vanished
                   else "missing (dual-view)" if o in rep.optimal else "missing (current view)")
            m.set_state(o, NodeState.MISSING, why)
            if remove:
                m.remove_object(o, reason=why)
    rep.missing = missing
    for o, c in rep.checks.items():
        ob = m.objects_by_id.get(o)
        if ob is None or ob.state == NodeState.APPEARED or o in missing or c.state not in (NodeState.STABLE, UNCERTAIN):
            continue
        # an object found Missing earlier (kept by the no-remove ablation) is Stable again only on positive
        # evidence: a detection associated with it, or a current-view score above tau_high
        if ob.state != NodeState.MISSING or c.state == NodeState.STABLE:
            m.set_state(o, NodeState.STABLE, f"stable (current view: {c.reason})")
    return rep
