"""gsplat (CUDA) backend, imported lazily so the package works without it."""

from __future__ import annotations

from types import ModuleType

import torch
from torch import Tensor

__all__ = ["gsplat_available", "load_gsplat", "rasterize_gsplat"]


def load_gsplat() -> ModuleType:
    """Import gsplat or raise ImportError with an install hint."""
    try:
        import gsplat
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise ImportError(
            "backend='gsplat' needs the gsplat package and a CUDA device: pip install gsplat"
        ) from exc
    return gsplat


def gsplat_available() -> bool:
    """True when gsplat imports and CUDA is available."""
    if not torch.cuda.is_available():
        return False
    try:
        load_gsplat()
    except ImportError:
        return False
    return True


def rasterize_gsplat(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near_plane: float,
    far_plane: float,
    backgrounds: Tensor | None,
    render_mode: str,
    eps2d: float,
    tile_size: int,
) -> tuple[Tensor, Tensor, dict]:
    """Call ``gsplat.rasterization`` (classic mode, no SH); pose gradients flow through ``viewmats``.

    gsplat pads channel counts it has no kernel for. Its per-axis ``radii [C, N, 2]`` are reduced
    to ``[C, N]`` (max over axes) in ``meta["radii"]`` to match the CPU backends.
    """
    gsplat = load_gsplat()
    render, alphas, meta = gsplat.rasterization(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height,
        near_plane=near_plane, far_plane=far_plane, eps2d=eps2d, backgrounds=backgrounds,
        render_mode=render_mode, tile_size=tile_size, packed=False, rasterize_mode="classic",
        sh_degree=None,
    )
    meta = dict(meta)
    radii = meta.get("radii")
    if radii is not None and radii.dim() == 3:
        meta["radii_xy"] = radii
        meta["radii"] = radii.max(dim=-1).values
    return render, alphas, meta
