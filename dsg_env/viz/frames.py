"""Drawing helpers for posed RGB-D frames: RGB | depth | instance panels and before/after figures."""

from __future__ import annotations

import hashlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402

from dsg_env.geometry import Frame  # noqa: E402

__all__ = ["before_after_figure", "colorize_depth", "colorize_instances", "frame_panel", "frame_panel_figure",
           "instance_colors"]


def colorize_depth(depth: np.ndarray, vmax: float | None = None, cmap: str = "turbo") -> np.ndarray:
    """``[H, W]`` metres -> ``[H, W, 3]`` uint8 colour image (invalid pixels black).

    Args:
        depth: planar depth, 0 where invalid.
        vmax: depth mapped to the top of the colour map (default: the 99th percentile).
        cmap: matplotlib colour map name.
    """
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    if vmax is None:
        vmax = float(np.percentile(d[valid], 99)) if valid.any() else 1.0
    x = np.clip(d / max(vmax, 1e-6), 0, 1)
    rgb = (plt.get_cmap(cmap)(x)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def instance_colors(ids) -> np.ndarray:
    """Deterministic ``[N, 3]`` uint8 colours for integer instance ids (0 -> black)."""
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    out = np.zeros((len(ids), 3), np.uint8)
    for k, i in enumerate(ids):
        if i != 0:
            h = hashlib.md5(str(int(i)).encode()).digest()
            out[k] = (64 + h[0] % 192, 64 + h[1] % 192, 64 + h[2] % 192)
    return out


def colorize_instances(instance: np.ndarray) -> np.ndarray:
    """``[H, W]`` int ids -> ``[H, W, 3]`` uint8 (each id its own colour, 0 black)."""
    inst = np.asarray(instance)
    uniq, inv = np.unique(inst.reshape(-1), return_inverse=True)
    return instance_colors(uniq)[inv].reshape(inst.shape + (3,))


def frame_panel(frame: Frame, gap: int = 4, depth_max: float | None = None) -> np.ndarray:
    """RGB | depth | instances side by side.

    Args:
        frame: a :class:`~dsg_env.geometry.Frame` (instances black when ``frame.instance`` is None).
        gap: white pixels between the panels.
        depth_max: depth at the top of the colour map (default: 99th percentile).

    Returns:
        ``[H, 3W + 2 gap, 3]`` uint8.
    """
    H, W = frame.height, frame.width
    inst = colorize_instances(frame.instance) if frame.instance is not None else np.zeros((H, W, 3), np.uint8)
    white = np.full((H, gap, 3), 255, np.uint8)
    return np.concatenate([frame.rgb, white, colorize_depth(frame.depth, depth_max), white, inst], axis=1)


def frame_panel_figure(frame: Frame, title: str = ""):
    """:func:`frame_panel` as a labelled matplotlib figure."""
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.3))
    images = [frame.rgb, colorize_depth(frame.depth),
              colorize_instances(frame.instance) if frame.instance is not None else np.zeros_like(frame.rgb)]
    valid = frame.depth[frame.depth > 0]
    dmax = float(np.percentile(valid, 99)) if valid.size else 1.0
    names = ["RGB", f"depth (0-{dmax:.1f} m)", f"instances ({len(np.unique(frame.instance)) if frame.instance is not None else 0})"]
    for ax, im, nm in zip(axes, images, names):
        ax.imshow(im)
        ax.set_title(nm)
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def _mask_box(instance: np.ndarray, iid: int):
    m = instance == iid
    if not m.any():
        return None
    r = np.nonzero(m.any(axis=1))[0]
    c = np.nonzero(m.any(axis=0))[0]
    return c[0], r[0], c[-1], r[-1]


def before_after_figure(before: Frame, after: Frame, moved: list[dict], occupancy: np.ndarray | None = None,
                        occupancy_extent=None, footprints=None, title: str = "", camera=None):
    """Before/after figure of a relocation event seen from the same camera.

    Args:
        before, after: frames of the same pose before and after the event.
        moved: one dict per relocated object: ``instance_id``, ``label``, ``old`` / ``new`` world
            ``[3]`` positions.
        occupancy: optional ``[rows, cols]`` bool top-down grid to draw the moves on.
        occupancy_extent: ``(x0, x1, y0, y1)`` of the grid in world metres.
        footprints: optional list of ``(min_xy, max_xy, label)`` furniture boxes for the map.
        title: figure title.
        camera: optional ``(x, y, yaw_deg)`` of the camera to draw on the map.

    Returns:
        A matplotlib figure.
    """
    has_map = occupancy is not None
    fig = plt.figure(figsize=(16 if has_map else 11, 5.6))
    n = 3 if has_map else 2
    axes = [fig.add_subplot(1, n, k + 1) for k in range(n)]
    palette = plt.get_cmap("tab10")
    for ax, f, name, key in ((axes[0], before, "before", "old"), (axes[1], after, "after", "new")):
        ax.imshow(f.rgb)
        ax.set_title(f"{name} (same camera)")
        ax.axis("off")
        for k, m in enumerate(moved):
            if f.instance is None:
                continue
            b = _mask_box(f.instance, int(m["instance_id"]))
            if b is None:
                continue
            c = palette(k % 10)
            ax.add_patch(patches.Rectangle((b[0] - 1.5, b[1] - 1.5), b[2] - b[0] + 3, b[3] - b[1] + 3, fill=False,
                                           lw=2.0, ec=c, ls="--" if key == "old" else "-"))
            ax.text(b[0], b[1] - 4, m["label"], color="white", fontsize=8,
                    bbox=dict(facecolor=c, alpha=0.8, pad=1, lw=0))
    if has_map:
        ax = axes[2]
        ax.imshow(~occupancy, cmap="gray", origin="lower", extent=occupancy_extent, vmin=-0.6, vmax=1)
        for lo, hi, label in footprints or []:
            ax.add_patch(patches.Rectangle(lo, hi[0] - lo[0], hi[1] - lo[1], fill=True, fc="#c8b89a", ec="#5a4a3a",
                                           lw=0.8, alpha=0.9))
            ax.text((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, label, fontsize=6, ha="center", va="center")
        for k, m in enumerate(moved):
            c = palette(k % 10)
            o, nw = np.asarray(m["old"]), np.asarray(m["new"])
            ax.plot(o[0], o[1], "o", mfc="none", mec=c, ms=7, mew=1.5)
            ax.plot(nw[0], nw[1], "o", color=c, ms=6)
            ax.annotate("", xy=nw[:2], xytext=o[:2], arrowprops=dict(arrowstyle="->", color=c, lw=1.5))
            ax.text(nw[0], nw[1] + 0.08, m["label"], color=c, fontsize=7, ha="center")
        if camera is not None:
            cx, cy, cyaw = camera
            ax.plot(cx, cy, "k^", ms=8)
            ax.annotate("", xy=(cx + 0.5 * np.cos(np.deg2rad(cyaw)), cy + 0.5 * np.sin(np.deg2rad(cyaw))),
                        xytext=(cx, cy), arrowprops=dict(arrowstyle="->", color="k", lw=1.5))
        ax.set_title("top view: old (ring) -> new (dot)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
