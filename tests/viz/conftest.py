"""Small constructed inputs for the figure tests and helpers to read pixels back from the PNGs."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgb

from dsg_env.data.io import read_image
from dsg_env.geometry import AABB
from dsg_env.graph.scene_graph import SceneGraph


def read_png(path) -> np.ndarray:
    """The written PNG as ``[H, W, 3]`` uint8 RGB."""
    with open(path, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    img = read_image(path)  # RGB order
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3, (img.dtype, img.shape)
    return img


def data_to_pixel(ax, x: float, y: float, height: int) -> tuple[int, int]:
    """``(row, col)`` of data point ``(x, y)`` in the saved image (saved at the figure's dpi)."""
    px, py = ax.transData.transform((x, y))
    return int(round(height - py)), int(round(px))


def color_fraction(img: np.ndarray, rows: slice, cols: slice, color, tol: int = 12) -> float:
    """Fraction of pixels in the window within ``tol`` (per channel) of ``color`` (hex or RGB floats)."""
    target = np.array(to_rgb(color)) * 255.0
    win = img[rows, cols].astype(np.float64)
    assert win.size > 0
    return float(np.mean(np.all(np.abs(win - target) <= tol, axis=-1)))


def box_window(ax, box: AABB, height: int, lo: float = 0.1, hi: float = 0.35) -> tuple[slice, slice]:
    """Pixel window over the lower-left part of a box's footprint (away from labels and edge lines)."""
    x0 = box.min[0] + lo * box.size[0]
    x1 = box.min[0] + hi * box.size[0]
    y0 = box.min[1] + lo * box.size[1]
    y1 = box.min[1] + hi * box.size[1]
    r0, c0 = data_to_pixel(ax, x0, y1, height)
    r1, c1 = data_to_pixel(ax, x1, y0, height)
    return slice(r0, r1 + 1), slice(c0, c1 + 1)


@pytest.fixture
def small_graph() -> SceneGraph:
    """Three objects in a row (stable table, appeared mug, missing chair) and two relations."""
    g = SceneGraph("viz-test")
    g.add_node("Table|1", "DiningTable", state="stable", box=AABB([0.5, 0.5, 0.0], [1.5, 1.5, 0.8]))
    g.add_node("Mug|2", "Mug", state="appeared", box=AABB([2.0, 0.5, 0.8], [3.0, 1.5, 0.9]))
    g.add_node("Chair|3", "Chair", state="missing", box=AABB([3.5, 0.5, 0.0], [4.5, 1.5, 1.0]))
    g.add_edge("Mug|2", "on", "Table|1")
    g.add_edge("Mug|2", "above", "Table|1")
    g.add_edge("Chair|3", "next to", "Mug|2")
    return g


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")
