"""Rendering the map's Gaussians from a camera: colour, depth, alpha and per-object channels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dsg_env.mapping.gaussians import GaussianStore
from dsg_env.splat import rasterization

__all__ = ["MapRender", "object_labels", "render_gaussians", "viewmat_from_pose"]


@dataclass
class MapRender:
    """One rendered view.

    Attributes:
        rgb: ``[H, W, 3]`` in [0, 1].
        depth: ``[H, W]`` accumulated depth ``sum_i w_i z_i`` (compare with ``alpha`` for expected depth).
        alpha: ``[H, W]`` accumulated opacity.
        objects: ``[H, W, M]`` composited object channels (weight of object ``object_ids[m]`` per pixel).
        object_ids: the ``M`` object ids of the channels.
        backend: rasterizer backend used.
    """

    rgb: Tensor
    depth: Tensor
    alpha: Tensor
    objects: Tensor
    object_ids: list[int]
    backend: str

    @property
    def expected_depth(self) -> Tensor:
        return torch.where(self.alpha > 1e-3, self.depth / self.alpha.clamp_min(1e-3), torch.zeros_like(self.depth))

    def object_masks(self, threshold: float = 0.5) -> np.ndarray:
        """``[M, H, W]`` bool masks: pixels where the object's composited weight exceeds ``threshold``."""
        return (self.objects.detach() > threshold).permute(2, 0, 1).cpu().numpy()


def viewmat_from_pose(T_wc: np.ndarray | Tensor, device: torch.device | str = "cpu") -> Tensor:
    """``[4, 4]`` world-to-camera float32 tensor from a camera-to-world pose."""
    T = torch.as_tensor(np.asarray(T_wc, dtype=np.float64) if not isinstance(T_wc, Tensor) else T_wc,
                        dtype=torch.float64)
    return torch.linalg.inv(T).to(device=device, dtype=torch.float32)


def object_labels(obj_ids: Tensor, object_ids: list[int]) -> Tensor:
    """``[N]`` int64: the channel of each Gaussian's object in ``object_ids`` (distinct ids), -1 if none."""
    hits = obj_ids[:, None] == torch.tensor(object_ids, device=obj_ids.device)[None, :]
    return torch.where(hits.any(dim=1), hits.to(torch.int8).argmax(dim=1), -1)


def render_gaussians(
    store: GaussianStore,
    K: np.ndarray,
    width: int,
    height: int,
    T_wc: np.ndarray | None = None,
    viewmat: Tensor | None = None,
    object_ids: list[int] | None = None,
    colors: Tensor | None = None,
    backend: str = "auto",
    subset: Tensor | None = None,
    labels_cache: Tensor | None = None,
) -> MapRender:
    """Render ``store`` (or the Gaussians where ``subset`` is true) with RGB + depth + object channels.

    Args:
        store: the Gaussians.
        K: ``[3, 3]`` intrinsics at the render size.
        width, height: render size.
        T_wc: camera-to-world pose, or give ``viewmat`` (world-to-camera, may require grad).
        object_ids: objects that get a channel of their own (one-hot features).
        colors: ``[N, 3]`` colours overriding the store's (e.g. white/black semantic renders).
        backend: rasterizer backend.
        subset: ``[N]`` bool, render only these Gaussians.
        labels_cache: ``object_labels(ids, object_ids)`` of the (subset's) Gaussians, when the caller renders
            the same objects many times (ignored when ``object_ids`` repeats an id).
    """
    dev = store.device
    if viewmat is None:
        if T_wc is None:
            raise ValueError("render_gaussians needs T_wc or viewmat")
        viewmat = viewmat_from_pose(T_wc, dev)
    object_ids = list(object_ids or [])
    means, quats, scales, opac = store.means, store.quats, store.scales, store.opacities
    cols = store.colors if colors is None else colors
    ids = store.obj_ids
    if subset is not None:
        means, quats, scales, opac, cols, ids = (t[subset] for t in (means, quats, scales, opac, cols, ids))
    labels = None
    if object_ids and labels_cache is not None and len(set(object_ids)) == len(object_ids):
        labels, feats = labels_cache, cols
    elif object_ids:
        if len(set(object_ids)) == len(object_ids):  # each Gaussian in at most one channel: label channels
            labels = object_labels(ids, object_ids)
            feats = cols
        else:
            hits = ids[:, None] == torch.tensor(object_ids, device=dev)[None, :]
            feats = torch.cat([cols, hits.to(cols.dtype)], dim=1)
    else:
        feats = cols
    Kt = torch.as_tensor(np.asarray(K), dtype=torch.float32, device=dev)[None]
    img, alpha, meta = rasterization(means, quats, scales, opac, feats, viewmat[None], Kt, int(width),
                                     int(height), render_mode="RGB+D", backend=backend, labels=labels,
                                     n_labels=len(object_ids) if labels is not None else 0)
    d = cols.shape[1]
    # one split (its backward one concatenation), not a zero-filled image per sliced channel group
    col, objects, depth = img[0].split([d, img.shape[-1] - d - 1, 1], dim=-1)
    return MapRender(
        rgb=col[..., :3] if d > 3 else col, depth=depth.squeeze(-1), alpha=alpha[0, ..., 0],
        objects=objects, object_ids=object_ids, backend=meta["backend"],
    )
