"""The map's Gaussians: raw (unactivated) parameters plus the object id each Gaussian belongs to.

Activations follow 3DGS: ``scales = exp(log_scales)``, ``opacities = sigmoid(opacity_logits)``,
``colors = sigmoid(color_logits)``, quaternions (wxyz) normalised by the rasterizer. Object id 0 is
the background set (walls, floor, unlabelled); every map object owns the Gaussians with its id.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = ["BACKGROUND_ID", "GaussianStore", "PARAM_NAMES"]

BACKGROUND_ID = 0
PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "color_logits")


def _logit(p: Tensor | np.ndarray | float, eps: float = 1e-4) -> Tensor:
    p = torch.as_tensor(p, dtype=torch.float32).clamp(eps, 1 - eps)
    return torch.log(p) - torch.log1p(-p)


@dataclass
class GaussianStore:
    """A growable set of Gaussians.

    Attributes:
        means: ``[N, 3]`` world positions.
        log_scales: ``[N, 3]``.
        quats: ``[N, 4]`` wxyz (not necessarily normalised).
        opacity_logits: ``[N]``.
        color_logits: ``[N, 3]``.
        obj_ids: ``[N]`` int64 object ids (0 = background).
    """

    means: Tensor
    log_scales: Tensor
    quats: Tensor
    opacity_logits: Tensor
    color_logits: Tensor
    obj_ids: Tensor

    @classmethod
    def empty(cls, device: str | torch.device = "cpu") -> GaussianStore:
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=device)  # noqa: E731
        return cls(z(0, 3), z(0, 3), z(0, 4), z(0), z(0, 3), torch.zeros(0, dtype=torch.int64, device=device))

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def device(self) -> torch.device:
        return self.means.device

    # -- activated views -----------------------------------------------------------------------
    @property
    def scales(self) -> Tensor:
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> Tensor:
        return torch.sigmoid(self.opacity_logits)

    @property
    def colors(self) -> Tensor:
        return torch.sigmoid(self.color_logits)

    # -- editing -------------------------------------------------------------------------------
    def append(self, means, scales, colors, obj_id: int | np.ndarray, opacity: float = 0.9, quats=None) -> None:
        """Add Gaussians from activated values (``scales [M,3]`` or ``[M]`` isotropic, ``colors [M,3]`` in [0,1],
        optional ``quats [M,4]`` wxyz, identity by default)."""
        dev = self.device
        means = torch.as_tensor(np.asarray(means), dtype=torch.float32, device=dev).reshape(-1, 3)
        m = means.shape[0]
        if m == 0:
            return
        scales = torch.as_tensor(np.asarray(scales), dtype=torch.float32, device=dev)
        if scales.ndim == 1:
            scales = scales[:, None].expand(m, 3)
        colors = torch.as_tensor(np.asarray(colors), dtype=torch.float32, device=dev).reshape(m, 3)
        ids = torch.as_tensor(np.broadcast_to(np.asarray(obj_id, dtype=np.int64), (m,)).copy(), device=dev)
        if quats is None:
            quats = torch.zeros(m, 4, device=dev)
            quats[:, 0] = 1.0
        else:
            quats = torch.as_tensor(np.asarray(quats), dtype=torch.float32, device=dev).reshape(m, 4)
        with torch.no_grad():
            self.means = torch.cat([self.means.detach(), means])
            self.log_scales = torch.cat([self.log_scales.detach(), torch.log(scales.clamp_min(1e-6))])
            self.quats = torch.cat([self.quats.detach(), quats])
            self.opacity_logits = torch.cat([self.opacity_logits.detach(), _logit(torch.full((m,), opacity)).to(dev)])
            self.color_logits = torch.cat([self.color_logits.detach(), _logit(colors).to(dev)])
            self.obj_ids = torch.cat([self.obj_ids, ids])

    def keep(self, mask: Tensor) -> int:
        """Keep only the Gaussians where ``mask`` is true; returns how many were removed."""
        mask = torch.as_tensor(mask, dtype=torch.bool, device=self.device)
        removed = int((~mask).sum())
        if removed:
            for name in PARAM_NAMES:
                setattr(self, name, getattr(self, name).detach()[mask])
            self.obj_ids = self.obj_ids[mask]
        return removed

    def relabel(self, old_id: int, new_id: int) -> None:
        self.obj_ids[self.obj_ids == old_id] = new_id

    def select(self, mask: Tensor) -> GaussianStore:
        """A detached copy of a subset (for the historical map)."""
        mask = torch.as_tensor(mask, dtype=torch.bool, device=self.device)
        return GaussianStore(*(getattr(self, n).detach()[mask].clone() for n in PARAM_NAMES),
                             self.obj_ids[mask].clone())

    def write_subset(self, mask: Tensor, sub: GaussianStore) -> None:
        """Put the parameters of ``sub`` (= ``self.select(mask)``, since changed) back at ``mask``."""
        mask = torch.as_tensor(mask, dtype=torch.bool, device=self.device)
        for name in PARAM_NAMES:
            t = getattr(self, name).detach().clone()
            t[mask] = getattr(sub, name).detach()
            setattr(self, name, t)

    def clone(self) -> GaussianStore:
        return self.select(torch.ones(len(self), dtype=torch.bool, device=self.device))

    def parameters(self) -> dict[str, Tensor]:
        """Make every parameter a leaf that requires grad, and return them by name."""
        out = {}
        for name in PARAM_NAMES:
            t = getattr(self, name).detach().clone().requires_grad_(True)
            setattr(self, name, t)
            out[name] = t
        return out

    def freeze(self) -> None:
        for name in PARAM_NAMES:
            setattr(self, name, getattr(self, name).detach())

    def object_counts(self) -> dict[int, int]:
        ids, counts = torch.unique(self.obj_ids, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids.tolist(), counts.tolist())}

    # -- persistence ---------------------------------------------------------------------------
    def to_numpy(self) -> dict[str, np.ndarray]:
        d = {n: getattr(self, n).detach().cpu().numpy() for n in PARAM_NAMES}
        d["obj_ids"] = self.obj_ids.cpu().numpy()
        return d

    @classmethod
    def from_numpy(cls, d: dict[str, np.ndarray], device: str | torch.device = "cpu") -> GaussianStore:
        missing = [n for n in (*PARAM_NAMES, "obj_ids") if n not in d]
        if missing:
            raise ValueError(f"Gaussian arrays are missing {missing}")
        return cls(*(torch.as_tensor(d[n], dtype=torch.float32, device=device) for n in PARAM_NAMES),
                   torch.as_tensor(d["obj_ids"], dtype=torch.int64, device=device))
