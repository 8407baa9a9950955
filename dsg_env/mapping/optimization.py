"""Window optimisation of the semantic Gaussian map (paper Section "Object Representation and Association", step 3).

The Gaussians of the current window are fitted through the differentiable rasterizer: colour L1 +
SSIM, depth L1 and the object channels against each keyframe's object masks (plus, on a revisit, the
absent-object evidence), then frozen. :class:`~dsg_env.mapping.semantic_map.SemanticGaussianMap`
calls these with itself.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
import torch

from dsg_env.mapping.keyframes import Keyframe
from dsg_env.mapping.render import object_labels, render_gaussians, viewmat_from_pose
from dsg_env.splat import drawn
from dsg_env.splat.losses import depth_l1_loss, l1_loss, ssim_loss
from dsg_env.splat.ssim import ssim_target

if TYPE_CHECKING:
    from dsg_env.mapping.semantic_map import SemanticGaussianMap

__all__ = ["drawn_in", "fit_targets", "occluded_pixels", "optimize", "window"]


def window(m: SemanticGaussianMap) -> list[Keyframe]:
    """The keyframes one optimisation fits: the current one, the previous one and random earlier ones."""
    n = m.config.optim.window
    if not m.keyframes:
        return []
    cur = m.keyframes[-1]
    earlier = m.keyframes[:-1]
    if m.config.optim.window_current_stage:  # a revisit fits only its own frames: earlier ones may be stale
        earlier = [k for k in earlier if k.stage == cur.stage]
    if not earlier or n <= 1:
        return [cur]
    recent = earlier[-1:]
    rest = earlier[:-1]
    picks = []
    if rest and n > 2:
        idx = m._rng.choice(len(rest), size=min(n - 2, len(rest)), replace=False)
        picks = [rest[i] for i in sorted(idx)]
    return [cur, *recent, *picks]


def optimize(m: SemanticGaussianMap, iterations: int | None = None, keyframes: list[Keyframe] | None = None,
             only: list[int] | None = None, lr_scale: dict[str, float] | None = None) -> list[float]:
    """Optimise the Gaussians on the current window; returns the loss per iteration.

    Args:
        iterations: iterations (default: the config's).
        keyframes: the keyframes to fit (default: the current window).
        only: object ids whose Gaussians move; every other Gaussian stays fixed (default: all).
        lr_scale: factors on the learning rates by parameter name (``opacity_logits``, ...).
    """
    t0 = time.perf_counter()
    cfg = m.config.optim
    iters = cfg.iterations if iterations is None else iterations
    frames = keyframes if keyframes is not None else window(m)
    if iters <= 0 or not frames or len(m.store) == 0:
        return []
    dev = m.store.device
    fits = fit_targets(m, frames, dev)
    full, sel = m.store, None
    if cfg.cull_undrawn:
        # Gaussians that no window keyframe draws get zero gradients, so a fresh Adam never moves them and
        # they stay undrawn: fitting the drawn ones alone gives the same Gaussians (up to float32 rounding of
        # vectorised kernels) for less work (the whole room's map against a few views: optimize was 76% of
        # an env observe)
        sel = drawn_in(m, frames).any(dim=0)
        if bool(sel.all()):
            sel = None
    work = full if sel is None else full.select(sel)
    params = work.parameters()
    f = lr_scale or {}
    lrs = {"means": cfg.lr_means, "color_logits": cfg.lr_colors, "opacity_logits": cfg.lr_opacity,
           "log_scales": cfg.lr_scales, "quats": cfg.lr_quats}
    opt = torch.optim.Adam([{"params": [params[k]], "lr": lr * f.get(k, 1.0)} for k, lr in lrs.items()])
    frozen = None
    if only is not None:
        frozen = ~torch.isin(work.obj_ids, torch.as_tensor(list(only), dtype=work.obj_ids.dtype, device=dev))
    losses = []
    # per fitted keyframe, what stays the same over the iterations: the SSIM statistics of its image and
    # the object channel of each Gaussian (the same floats as recomputing them every iteration)
    consts = [(ssim_target(rgb), object_labels(work.obj_ids, ids) if ids and len(set(ids)) == len(ids) else None)
              for _, ids, rgb, *_ in fits]
    for it in range(iters):
        kf, ids, rgb, depth, onehot, vm, weight = fits[it % len(fits)]
        rgb_stats, labels = consts[it % len(fits)]
        r = render_gaussians(work, kf.K, m.config.width, m.config.height, viewmat=vm,
                             object_ids=ids, backend=m.config.backend, labels_cache=labels)
        loss = (1 - cfg.w_ssim) * l1_loss(r.rgb, rgb) + cfg.w_ssim * ssim_loss(r.rgb, rgb_stats)
        loss = loss + cfg.w_depth * depth_l1_loss(r.depth, depth)
        if ids:
            err = (r.objects - onehot).abs()
            loss = loss + cfg.w_semantic * (err if weight is None else err * weight).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if frozen is not None:  # zero gradients keep Adam's step at exactly zero for a fresh optimiser
            for k in lrs:
                if params[k].grad is not None:
                    params[k].grad[frozen] = 0.0
        opt.step()
        losses.append(float(loss.detach()))
        m.backend_used = r.backend
    work.freeze()
    if sel is not None:
        full.write_subset(sel, work)
    m.timings["optimize"] += time.perf_counter() - t0
    return losses

def drawn_in(m: SemanticGaussianMap, frames: list[Keyframe]) -> torch.Tensor:
    """``[len(frames), N]`` bool: the Gaussians the rasterizer draws in each of ``frames``."""
    s, dev = m.store, m.store.device
    vms = torch.stack([viewmat_from_pose(kf.T_wc, dev) for kf in frames])
    Ks = torch.stack([torch.as_tensor(np.asarray(kf.K), dtype=torch.float32, device=dev) for kf in frames])
    return drawn(s.means, s.quats, s.scales, s.opacities, vms, Ks, m.config.width, m.config.height,
                 backend=m.config.backend)

def occluded_pixels(m: SemanticGaussianMap, kf: Keyframe, oid: int, margin: float) -> torch.Tensor:
    """``[H, W]`` bool: where the keyframe's observed depth lies nearer than object ``oid``'s own surface (its
    Gaussians rendered alone) by more than ``margin``: something in front of it there, the view says nothing
    about whether it is still in its place."""
    dev = m.store.device
    with torch.no_grad():
        own = render_gaussians(m.store, kf.K, m.config.width, m.config.height, T_wc=kf.T_wc,
                               subset=m.store.obj_ids == oid, backend=m.config.backend)
        d = torch.as_tensor(kf.depth, dtype=torch.float32, device=dev)
        return (own.alpha > 1e-3) & (d > 0) & (d < own.expected_depth - margin)


def fit_targets(m: SemanticGaussianMap, frames: list[Keyframe], dev) -> list[tuple]:
    """Per keyframe of ``frames``: (keyframe, object ids, rgb, depth, object one-hots, viewmat, weights) to fit.

    ``weights`` is None (every object channel counts at every pixel) or ``[H, W, len(ids)]``: 0 where an absent
    object's channel is not supervised (``OptimConfig.absent_occlusion_margin``: something observed in front of it).
    """
    cfg = m.config.optim
    targets = []
    for kf in frames:
        ids = [int(i) for i in np.unique(kf.labels) if i != 0 and int(i) in m.objects_by_id]
        absent: list[int] = []
        if cfg.absent_objects and m.stage > 0:
            # negative evidence on a revisit: an earlier-stage object the map renders in this view but the
            # keyframe did not detect is supervised towards its category's detected pixels (none, when it
            # moved away; its duplicate's mask, when the detection went to another fragment of it)
            seen = set(ids)
            absent = [o for o in m.visible_objects(kf.K, kf.T_wc, m.config.width, m.config.height,
                                                      min_fraction=cfg.absent_min_in_frustum)
                      if o not in seen and m.objects_by_id[o].stage_created < m.stage]
        cap = m.config.optim.max_objects_per_render
        ids, absent = ids[:cap], absent[: max(0, cap - len(ids))]
        rgb = torch.as_tensor(kf.rgb, dtype=torch.float32, device=dev) / 255.0
        depth = torch.as_tensor(kf.depth, dtype=torch.float32, device=dev)
        lab = torch.as_tensor(kf.labels, device=dev)
        onehot = (lab[..., None] == torch.tensor(ids, device=dev, dtype=lab.dtype)).to(torch.float32) \
            if ids else torch.zeros(*lab.shape, 0, device=dev)
        weight = None
        if absent and cfg.absent_occlusion_margin is not None:
            # an absent object is supervised only where the view shows its place: pixels observed in front of
            # its own surface are hidden behind something, not evidence that it left
            hidden = [occluded_pixels(m, kf, o, cfg.absent_occlusion_margin) for o in absent]
            if any(bool(h.any()) for h in hidden):
                weight = torch.cat([torch.ones(*lab.shape, len(ids), device=dev)]
                                   + [(~h).to(torch.float32)[..., None] for h in hidden], dim=-1)
        if absent:
            same = [[i for i in ids if m.objects_by_id[i].label == m.objects_by_id[o].label] or [-1]
                    for o in absent]
            onehot = torch.cat([onehot] + [torch.isin(lab, torch.tensor(s_, device=dev, dtype=lab.dtype))
                                           .to(torch.float32)[..., None] for s_ in same], dim=-1)
            ids = ids + absent
        targets.append((kf, ids, rgb, depth, onehot, viewmat_from_pose(kf.T_wc, dev), weight))
    return targets
