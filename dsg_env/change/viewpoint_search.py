"""Gradient descent on a virtual camera pose for the optimal-viewpoint comparison (Eq. 7)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from dsg_env.change.config import OptimalViewConfig
from dsg_env.change.optimal_view import optimal_view_loss, semantic_render
from dsg_env.change.pose_validity import project_to_valid
from dsg_env.geometry import invert_pose
from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.mapping.render import viewmat_from_pose
from dsg_env.splat.pose import apply_pose_delta

__all__ = ["render_mask_of", "search_viewpoint", "ViewpointResult"]


@dataclass
class ViewpointResult:
    T_wc: np.ndarray  # the optimised virtual camera-to-world pose (R*, t*)
    T_start: np.ndarray
    losses: list[float] = field(default_factory=list)
    frustum: list[float] = field(default_factory=list)
    vis: list[float] = field(default_factory=list)
    coverage_start: float = 0.0  # mean of I_hat (fraction of the image showing the uncertain objects)
    coverage_end: float = 0.0
    in_view_start: float = 0.0  # mean visibility score s_k over the objects' points
    in_view_end: float = 0.0


def search_viewpoint(
    store: GaussianStore,
    target_ids: list[int],
    K: np.ndarray,
    width: int,
    height: int,
    T_start: np.ndarray,
    cfg: OptimalViewConfig,
    floor_z: float = 0.0,
    backend: str = "auto",
) -> ViewpointResult:
    """Optimise ``(R, t)`` from ``T_start`` to see the objects ``target_ids`` fully and large.

    The pose is ``exp(xi^) @ viewmat`` (a 6-vector increment, Adam); after every step it is retracted
    to the nearest valid pose (:func:`project_to_valid`) and the increment is folded into the base.
    """
    dev = store.device
    ids = torch.tensor(target_ids, device=dev)
    target = (store.obj_ids[:, None] == ids[None]).any(dim=1)
    pts = [store.means.detach()[store.obj_ids == i] for i in target_ids]
    pts = [p for p in pts if len(p)]
    res = ViewpointResult(T_wc=T_start.copy(), T_start=T_start.copy())
    if not pts:
        return res
    Kt = torch.as_tensor(K, dtype=torch.float32, device=dev)
    sv = cfg.render_scale
    wv, hv = max(8, int(round(width * sv))), max(8, int(round(height * sv)))
    Kv = Kt.clone()
    Kv[0] *= wv / width
    Kv[1] *= hv / height
    obstacles = store.means.detach()[~target].cpu().numpy()
    if len(obstacles) > 4000:
        obstacles = obstacles[np.random.default_rng(0).choice(len(obstacles), 4000, replace=False)]
    frozen = GaussianStore(*(t.detach() for t in (store.means, store.log_scales, store.quats,
                                                  store.opacity_logits, store.color_logits)), store.obj_ids)
    xi = torch.zeros(6, device=dev, requires_grad=True)
    opt = torch.optim.Adam([xi], lr=cfg.lr_translation)
    r = cfg.lr_rotation / cfg.lr_translation  # xi = (v, w): per-part step sizes under one Adam lr
    lr_scale = torch.tensor([1.0, 1.0, 1.0, r, r, r], device=dev)
    T = T_start.copy()
    for it in range(cfg.iterations + 1):
        base = viewmat_from_pose(T, dev)
        vm = apply_pose_delta(base, xi * lr_scale)
        loss, parts = optimal_view_loss(frozen, target, pts, vm, Kt, width, height, cfg.alpha, cfg.delta,
                                        K_vis=Kv, vis_size=(wv, hv), backend=backend)
        cov = float(parts["image"].mean())
        if it == 0:
            res.coverage_start = cov
            res.in_view_start = 1 - float(np.sqrt(max(parts["frustum"], 0.0) / len(pts)))
        res.losses.append(float(loss.detach()))
        res.frustum.append(parts["frustum"])
        res.vis.append(parts["vis"])
        if it == cfg.iterations:
            res.coverage_end = cov
            res.in_view_end = 1 - float(np.sqrt(max(parts["frustum"], 0.0) / len(pts)))
            break
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        with torch.no_grad():
            vm_new = apply_pose_delta(base, xi * lr_scale).double().cpu().numpy()
            T = project_to_valid(invert_pose(vm_new), T_start, obstacles, floor_z, cfg)
            xi.zero_()
    res.T_wc = T
    return res


def render_mask_of(store: GaussianStore, obj_id: int, K: np.ndarray, width: int, height: int, T_wc: np.ndarray,
                   backend: str = "auto", threshold: float = 0.5) -> np.ndarray:
    """``[H, W]`` bool rendered mask of one object (occluders included, so only its visible part)."""
    with torch.no_grad():
        img = semantic_render(store, store.obj_ids == obj_id, viewmat_from_pose(T_wc, store.device),
                              torch.as_tensor(K, dtype=torch.float32, device=store.device), width, height, backend)
    return (img > threshold).cpu().numpy()
