"""The one public rasterization entry of dsg-env, shaped like ``gsplat.rasterization``."""

from __future__ import annotations

import torch
from torch import Tensor

from dsg_env.splat._torch_ref import project_gaussians, rasterize_pairs

__all__ = ["BACKENDS", "RENDER_MODES", "drawn", "rasterization", "resolve_backend"]

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
BACKENDS = ("auto", "torch", "cpu", "gsplat")


def resolve_backend(backend: str, device: torch.device) -> str:
    """The backend ``backend`` stands for on ``device``: ``auto`` is gsplat on CUDA when it imports, else cpu.

    Args:
        backend: one of :data:`BACKENDS`.
        device: the device of the input tensors.

    Returns:
        ``"torch"``, ``"cpu"`` or ``"gsplat"``.
    """
    assert backend in BACKENDS, f"backend must be one of {BACKENDS}, got {backend!r}"
    if backend == "auto":
        if device.type == "cuda":
            from dsg_env.splat._gsplat import gsplat_available

            if gsplat_available():
                return "gsplat"
            return "torch"  # the CPU kernels need host memory; the torch reference runs anywhere
        return "cpu"
    if backend == "cpu" and device.type != "cpu":
        raise ValueError(f"backend='cpu' needs CPU tensors, got device {device}")
    if backend == "gsplat" and device.type != "cuda":
        raise ValueError(f"backend='gsplat' needs CUDA tensors, got device {device}")
    return backend


def _check_inputs(means, quats, scales, opacities, colors, viewmats, Ks, width, height, backgrounds,
                  render_mode, eps2d):
    N = means.shape[0] if means.dim() == 2 else -1
    assert means.dim() == 2 and means.shape[1] == 3, f"means must be [N, 3], got {tuple(means.shape)}"
    assert quats.shape == (N, 4), f"quats must be [N, 4] = [{N}, 4] (wxyz), got {tuple(quats.shape)}"
    assert scales.shape == (N, 3), f"scales must be [N, 3] = [{N}, 3], got {tuple(scales.shape)}"
    assert opacities.shape == (N,), f"opacities must be [N] = [{N}], got {tuple(opacities.shape)}"
    assert viewmats.dim() == 3 and viewmats.shape[1:] == (4, 4), (
        f"viewmats must be [C, 4, 4], got {tuple(viewmats.shape)}"
    )
    C = viewmats.shape[0]
    assert C >= 1, f"need at least one camera, got viewmats {tuple(viewmats.shape)}"
    assert Ks.shape == (C, 3, 3), f"Ks must be [C, 3, 3] = [{C}, 3, 3], got {tuple(Ks.shape)}"
    assert (colors.dim() == 2 and colors.shape[0] == N) or (
        colors.dim() == 3 and colors.shape[:2] == (C, N)
    ), f"colors must be [N, D] or [C, N, D] with N={N}, C={C}, got {tuple(colors.shape)}"
    assert colors.shape[-1] >= 1, f"colors need at least one channel, got {tuple(colors.shape)}"
    assert render_mode in RENDER_MODES, f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}"
    assert isinstance(width, int) and width > 0, f"width must be a positive int, got {width!r}"
    assert isinstance(height, int) and height > 0, f"height must be a positive int, got {height!r}"
    assert eps2d >= 0, f"eps2d must be >= 0, got {eps2d}"
    D = colors.shape[-1]
    if backgrounds is not None and render_mode not in ("D", "ED"):
        assert backgrounds.shape == (C, D), (
            f"backgrounds must be [C, D] = [{C}, {D}], got {tuple(backgrounds.shape)}"
        )
    dtype = means.dtype
    assert dtype in (torch.float32, torch.float64), f"means must be float32 or float64, got {dtype}"
    named = {"quats": quats, "scales": scales, "opacities": opacities, "colors": colors,
             "viewmats": viewmats, "Ks": Ks}
    for name, t in named.items():
        assert t.dtype == dtype, f"{name} has dtype {t.dtype}, means has {dtype}: use one dtype"
        assert t.device == means.device, f"{name} is on {t.device}, means on {means.device}"
    for name, t in {"means": means, **named}.items():
        # a NaN/inf entry makes the sum non-finite (one reduction, no [N] mask); a finite sum can still
        # overflow, so a non-finite one is checked entry by entry
        if not bool(torch.isfinite(t.detach().sum())) and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).reshape(t.shape[0], -1).any(-1).sum())
            raise ValueError(f"{name} contains NaN/inf values ({bad} of {t.shape[0]} rows)")
    if N > 0:  # (the values are finite here: one min/max reduction per test, the mask only on failure)
        qn = quats.detach().norm(dim=-1)
        if bool(qn.min() < 1e-12):
            raise ValueError(f"quats has {int((qn < 1e-12).sum())} zero-norm rows; cannot normalise")
        if bool(scales.detach().min() <= 0):
            raise ValueError("scales must be activated (all > 0); apply exp() to log-scales first")
        lo, hi = torch.aminmax(opacities.detach())
        if bool(lo < 0) or bool(hi > 1):
            raise ValueError("opacities must be in [0, 1]; apply sigmoid() to logits first")


def rasterization(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    backgrounds: Tensor | None = None,
    render_mode: str = "RGB",
    eps2d: float = 0.3,
    backend: str = "auto",
    tile_size: int = 16,
    truncate: bool = True,
    labels: Tensor | None = None,
    n_labels: int = 0,
) -> tuple[Tensor, Tensor, dict]:
    """Render 3D Gaussians into C pinhole cameras, differentiably (gsplat ``rasterization`` contract).

    Gaussians are projected with EWA splatting (the Jacobian's x/z, y/z clamped to 1.3x the field
    of view as in gsplat, ``eps2d`` added to the 2D covariance), culled outside ``(near, far)`` and
    off the image, given an opacity-aware 3-sigma footprint, sorted by depth and alpha-composited
    front to back: ``alpha = min(0.99, o exp(-sigma))``, skipped below 1/255, stopping before the
    transmittance would reach 1e-4.

    Note:
        Gradients flow to ``means``, ``quats``, ``scales``, ``opacities``, ``colors``,
        ``backgrounds`` and ``viewmats`` on every backend; build ``viewmats`` with
        :func:`dsg_env.splat.pose.apply_pose_delta` to optimise a camera pose.

    Note:
        Quaternions are normalised internally (any non-zero norm is accepted, as in gsplat); zero
        quaternions, non-finite values, non-positive scales and opacities outside [0, 1] raise
        ``ValueError``. N = 0, or every Gaussian behind the camera, renders the background.

    Note:
        ``colors`` may carry any number D of channels (RGB plus object one-hots or a semantic
        channel): they are composited like RGB. ``render_mode`` adds depth: ``"D"`` accumulated
        depth ``sum_i w_i z_i``, ``"ED"`` expected depth ``D / alpha``; ``"RGB+D"``/``"RGB+ED"``
        append it as the last channel. Backgrounds never apply to the depth channel.

    Note:
        ``labels`` (``[N]`` int, -1 for none) with ``n_labels = M`` adds M one-hot channels after
        ``colors``: a Gaussian composites its weight into channel ``labels[i]`` (what
        ``one_hot(labels, M)`` features would give, so M object masks cost one channel, not M, in the
        cpu kernels; the other backends composite the one-hots). No gradient flows to labels, no
        background applies to them; RGB render modes only.

    Example:
        >>> import torch
        >>> from dsg_env.splat import rasterization
        >>> N = 100
        >>> means = torch.randn(N, 3) * 0.3 + torch.tensor([0.0, 0.0, 2.0])
        >>> quats = torch.randn(N, 4)
        >>> scales, opac = torch.full((N, 3), 0.02), torch.full((N,), 0.8)
        >>> colors, view = torch.rand(N, 4), torch.eye(4)[None]
        >>> K = torch.tensor([[[80.0, 0, 40], [0, 80.0, 30], [0, 0, 1]]])
        >>> img, alpha, meta = rasterization(means, quats, scales, opac, colors, view, K, 80, 60,
        ...                                  render_mode="RGB+ED", backend="cpu")
        >>> img.shape, alpha.shape, meta["backend"]
        (torch.Size([1, 60, 80, 5]), torch.Size([1, 60, 80, 1]), 'cpu')

    Args:
        means: ``[N, 3]`` world positions.
        quats: ``[N, 4]`` wxyz rotations.
        scales: ``[N, 3]`` activated scales.
        opacities: ``[N]`` activated opacities.
        colors: ``[N, D]`` or ``[C, N, D]`` features.
        viewmats: ``[C, 4, 4]`` world-to-camera matrices (``inv(T_wc)``).
        Ks: ``[C, 3, 3]`` intrinsics.
        width: image width W.
        height: image height H.
        near_plane: near clipping depth.
        far_plane: far clipping depth.
        backgrounds: ``[C, D]`` colours behind the Gaussians (default black).
        render_mode: one of ``"RGB" | "D" | "ED" | "RGB+D" | "RGB+ED"``.
        eps2d: low-pass term added to the 2D covariance diagonal.
        backend: ``"auto" | "torch" | "cpu" | "gsplat"``; auto is gsplat on CUDA (when it
            imports), else the numba CPU kernels.
        tile_size: tile edge in pixels (cpu and gsplat backends).
        truncate: False disables the footprint, the 1/255 threshold and the early stop so that the
            render is a smooth function (finite-difference checks); not supported by gsplat.
        labels: ``[N]`` integer label channel of each Gaussian (-1: none), or None.
        n_labels: the number M of label channels (``labels`` < M).

    Returns:
        ``render_colors [C, H, W, X]`` (X = D + M, 1 or D + M + 1), ``render_alphas [C, H, W, 1]`` and
        ``meta`` with ``backend``, ``means2d [C, N, 2]``, ``radii [C, N]`` (int, 0 if culled),
        ``radii_xy [C, N, 2]``, ``depths [C, N]``, ``conics [C, N, 3]``, ``width``, ``height``,
        ``n_cameras``, ``render_mode`` (and ``n_isects``, ``tile_size`` for cpu).
    """
    _check_inputs(means, quats, scales, opacities, colors, viewmats, Ks, width, height, backgrounds,
                  render_mode, eps2d)
    used = resolve_backend(backend, means.device)
    C, N = viewmats.shape[0], means.shape[0]
    if labels is not None:
        assert labels.shape == (N,) and not labels.dtype.is_floating_point, (
            f"labels must be [N] = [{N}] integers, got {tuple(labels.shape)} {labels.dtype}")
        assert render_mode in ("RGB", "RGB+D", "RGB+ED"), f"labels need an RGB render mode, got {render_mode!r}"
        assert int(n_labels) >= 0, f"n_labels must be >= 0, got {n_labels}"
        if N and bool(labels.max() >= int(n_labels)):
            raise ValueError(f"labels has entries >= n_labels={n_labels}")
        if backgrounds is not None:  # none behind the label channels
            backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(C, int(n_labels))], dim=-1)
        if used != "cpu":  # the other backends composite dense one-hot features
            onehot = (labels[:, None] == torch.arange(int(n_labels), device=labels.device)).to(colors.dtype)
            colors = torch.cat([colors, onehot if colors.dim() == 2 else onehot[None].expand(C, N, -1)], dim=-1)
            labels = None
    if used == "gsplat":
        if not truncate:
            raise ValueError("truncate=False is only supported by the 'torch' and 'cpu' backends")
        from dsg_env.splat._gsplat import rasterize_gsplat

        render, alphas, meta = rasterize_gsplat(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane,
            far_plane, backgrounds, render_mode, eps2d, tile_size,
        )
        meta.update(backend="gsplat", width=width, height=height, n_cameras=C, render_mode=render_mode)
        return render, alphas, meta

    if used == "cpu" and not Ks.requires_grad:
        from dsg_env.splat._cpu_project import project_cpu

        proj = project_cpu(means, quats, scales, opacities, viewmats, Ks, width, height, near_plane,
                           far_plane, eps2d, truncate)
    else:
        proj = project_gaussians(means, quats, scales, opacities, viewmats, Ks, width, height,
                                 near_plane, far_plane, eps2d, truncate)
    feats = colors if colors.dim() == 3 else colors[None].expand(C, N, colors.shape[-1])
    if render_mode in ("D", "ED"):
        feats = proj.depths[..., None]
    elif render_mode in ("RGB+D", "RGB+ED"):
        feats = torch.cat([feats, proj.depths[..., None]], dim=-1)

    meta: dict = {}
    if used == "torch":
        render, alphas = rasterize_pairs(proj, feats, width, height, truncate)
    else:
        from dsg_env.splat._cpu import rasterize_cpu

        # the kernels put the label channels after the colours, before depth
        render, alphas, info = rasterize_cpu(proj, feats, width, height, tile_size, truncate, labels, n_labels,
                                             labels_at=min(colors.shape[-1], feats.shape[-1]))
        meta.update(n_isects=info["n_isects"], tile_size=tile_size)

    has_depth = render_mode != "RGB"
    if render_mode in ("ED", "RGB+ED"):
        depth = render[..., -1:] / alphas.clamp(min=1e-10)
        render = torch.cat([render[..., :-1], depth], dim=-1)
    if backgrounds is not None and render_mode not in ("D", "ED"):
        bg = backgrounds[:, None, None, :] * (1.0 - alphas)
        if has_depth:
            render = torch.cat([render[..., :-1] + bg, render[..., -1:]], dim=-1)
        else:
            render = render + bg
    radii_xy = proj.radii
    meta.update(
        backend=used, means2d=proj.means2d, radii=radii_xy.max(dim=-1).values, radii_xy=radii_xy,
        depths=proj.depths, conics=proj.conics, opacities=proj.opacities, width=width, height=height,
        n_cameras=C, render_mode=render_mode,
    )
    return render, alphas, meta


def drawn(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, viewmats: Tensor, Ks: Tensor,
          width: int, height: int, near_plane: float = 0.01, far_plane: float = 1e10, eps2d: float = 0.3,
          backend: str = "auto", truncate: bool = True) -> Tensor:
    """``[C, N]`` bool: the Gaussians :func:`rasterization` with these arguments draws in each camera.

    It runs the projection :func:`rasterization` runs (no gradient): a Gaussian it culls (footprint
    off the image, outside ``(near, far)``, opacity below 1/255) takes part in no pixel and gets a zero
    gradient. On gsplat (its own culling) every entry is True.
    """
    used = resolve_backend(backend, means.device)
    C, N = viewmats.shape[0], means.shape[0]
    if used == "gsplat":
        return torch.ones(C, N, dtype=torch.bool, device=means.device)
    with torch.no_grad():
        if used == "cpu" and not Ks.requires_grad:
            from dsg_env.splat._cpu_project import project_cpu

            proj = project_cpu(means, quats, scales, opacities, viewmats, Ks, width, height, near_plane, far_plane,
                               eps2d, truncate)
        else:
            proj = project_gaussians(means, quats, scales, opacities, viewmats, Ks, width, height, near_plane,
                                     far_plane, eps2d, truncate)
    return (proj.radii[..., 0] > 0) & (proj.radii[..., 1] > 0)
