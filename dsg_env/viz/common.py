"""Shared pieces of the figure helpers: state colours, atomic PNG saving, figure -> pixels."""

from __future__ import annotations

import io
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from dsg_env.graph.state import UNCERTAIN, NodeState  # noqa: E402
from dsg_env.io import write_bytes_atomic  # noqa: E402

__all__ = ["STATE_COLORS", "figure_to_array", "new_axes", "save_figure", "state_color", "to_uint8_image"]

# the paper's three node states (+ the current-view stage's internal "uncertain")
STATE_COLORS: dict[str, str] = {
    NodeState.STABLE: "#2ca02c",  # green
    NodeState.APPEARED: "#1f77b4",  # blue
    NodeState.MISSING: "#d62728",  # red
    UNCERTAIN: "#ff7f0e",  # orange
}
_UNKNOWN_COLOR = "#7f7f7f"


def state_color(state: str) -> str:
    """Hex colour of a node state (grey for anything unknown)."""
    return STATE_COLORS.get(str(state), _UNKNOWN_COLOR)


def new_axes(ax=None, figsize=(7.0, 7.0)):
    """``(fig, ax)``: the given axes and its figure, or a fresh single-axes figure."""
    if ax is not None:
        return ax.figure, ax
    fig, ax = plt.subplots(figsize=figsize)
    return fig, ax


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 100, close: bool = False,
                fsync: bool = True) -> os.PathLike:
    """Write ``fig`` as a PNG atomically (temp file + rename: readers never see half a file).

    Args:
        fig: the figure.
        path: target ``.png`` path; parent folders are created.
        dpi: resolution.
        close: close the figure afterwards (frees its memory in long loops).
        fsync: flush to disk before the rename.

    Returns:
        The target path.
    """
    if not isinstance(fig, Figure):
        raise TypeError(f"save_figure expects a matplotlib Figure, got {type(fig).__name__}")
    if not str(path).lower().endswith(".png"):
        raise ValueError(f"save_figure writes PNG: the path must end in .png, got {str(path)!r}")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    out = write_bytes_atomic(path, buf.getvalue(), fsync=fsync)
    if close:
        plt.close(fig)
    return out


def figure_to_array(fig: Figure) -> np.ndarray:
    """Draw ``fig`` on its Agg canvas and return the pixels, ``[H, W, 3]`` uint8 (row 0 at the top)."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def to_uint8_image(img, name: str = "image") -> np.ndarray:
    """``[H, W, 3]`` (or ``[H, W]``) uint8 / float in [0, 1] array or tensor -> ``[H, W, 3]`` uint8."""
    if hasattr(img, "detach"):
        img = img.detach().cpu().numpy()
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    if a.ndim != 3 or a.shape[-1] not in (3, 4):
        raise ValueError(f"{name} must be [H, W, 3] (or [H, W]), got shape {a.shape}")
    a = a[..., :3]
    if a.dtype == np.uint8:
        return a
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite values")
    return (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
