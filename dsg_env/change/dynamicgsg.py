"""DynamicGSG's change rule (the baseline): render *before* optimising, one SSIM threshold.

The new frame is judged against the map as it stood before the frame was integrated (no new
Gaussians seeded from it, no optimisation with it), as DynamicGSG compares the existing map's
render with the incoming observation.

As in its public code: an object is removed when the SSIM between its rendered region and the
observation falls below 0.15, skipping objects with under 50% of their Gaussians in the frustum,
a visible/full rendered mask-area ratio under 0.5 (occluded or truncated), or a mask under 2000 px at
640x480 (scaled to the image size here); removal also deletes the background Gaussians inside the
object's box scaled by 1.05.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dsg_env.change.current_view import ViewCheck, masked_rgb_ssim
from dsg_env.change.states import NodeState
from dsg_env.geometry import Frame
from dsg_env.mapping.gaussians import BACKGROUND_ID
from dsg_env.mapping.render import render_gaussians
from dsg_env.mapping.semantic_map import SemanticGaussianMap, resize_frame

__all__ = ["dynamicgsg_update", "DynamicGSGConfig"]


@dataclass
class DynamicGSGConfig:
    ssim_threshold: float = 0.15
    min_in_frustum: float = 0.5
    min_area_ratio: float = 0.5
    min_mask_fraction: float = 2000 / (640 * 480)
    box_scale: float = 1.05


def dynamicgsg_update(m: SemanticGaussianMap, frame: Frame, cfg: DynamicGSGConfig, remove: bool = True,
                      skip: set[int] | frozenset = frozenset()) -> dict[int, ViewCheck]:
    """Judge and remove objects seen by ``frame`` on the map as it is (before integrating the frame)."""
    W, H = m.config.width, m.config.height
    kf = resize_frame(frame, W, H)
    vis = [o for o in m.visible_objects(kf.K, kf.T_wc, W, H) if o not in skip]
    if not vis:
        return {}
    r = m.render(kf.K, kf.T_wc, W, H, object_ids=vis)
    masks = r.object_masks()
    obs = torch.as_tensor(kf.rgb, dtype=torch.float32) / 255.0
    out = {}
    for k, o in enumerate(vis):
        frac = m.in_frustum_fraction(o, kf.K, kf.T_wc, W, H)
        n = int(masks[k].sum())
        if frac < cfg.min_in_frustum:
            out[o] = ViewCheck(o, None, None, f"only {frac:.0%} in frustum", n)
            continue
        if n < cfg.min_mask_fraction * W * H:
            out[o] = ViewCheck(o, None, None, f"mask too small ({n} px)", n)
            continue
        alone = _render_alone(m, o, kf)
        ratio = n / max(int(alone.sum()), 1)
        if ratio < cfg.min_area_ratio:
            out[o] = ViewCheck(o, None, None, f"visible/full mask area {ratio:.2f}", n)
            continue
        lam = masked_rgb_ssim(r.rgb, obs, masks[k])
        out[o] = ViewCheck(o, lam, NodeState.MISSING if lam < cfg.ssim_threshold else NodeState.STABLE, "dynamicgsg", n)
    for o, c in out.items():
        if c.state == NodeState.MISSING and o in m.objects_by_id:
            m.set_state(o, NodeState.MISSING, "missing (dynamicgsg)")
            if remove:
                pts = m.object_points(o, 0.0)
                extra = None
                if len(pts):
                    lo, hi = pts.min(0), pts.max(0)
                    c0, half = (lo + hi) / 2, (hi - lo) / 2 * cfg.box_scale
                    means = m.store.means.detach().cpu().numpy()
                    inside = np.all(np.abs(means - c0) <= half, axis=1)
                    extra = torch.as_tensor(inside & (m.store.obj_ids.cpu().numpy() == BACKGROUND_ID))
                m.remove_object(o, reason="missing (dynamicgsg)", extra_gaussians=extra)
    return out


def _render_alone(m: SemanticGaussianMap, o: int, kf) -> np.ndarray:
    """The object's mask rendered without any occluder."""
    sub = m.store.obj_ids == o
    with torch.no_grad():
        r = render_gaussians(m.store, kf.K, m.config.width, m.config.height, T_wc=kf.T_wc, subset=sub,
                             backend=m.config.backend)
    return r.alpha.cpu().numpy() > 0.5
