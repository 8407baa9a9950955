"""Figures for the demo, notebooks and benchmarks (matplotlib, Agg backend; headless-safe).

Modules: ``frames`` (RGB | depth | instance panels, before/after), ``topdown`` (top-down map of a
scene graph), ``graph_plot`` (node-link drawing), ``compare`` (render vs observation with SSIM,
optimal viewpoint), ``plots`` (benchmark bars and scatter), ``cloud`` (coloured PLY export).
Every figure function returns a matplotlib ``Figure``; :func:`save_figure` writes it as PNG atomically.
"""

import matplotlib

matplotlib.use("Agg")

from dsg_env.viz.common import STATE_COLORS, figure_to_array, save_figure  # noqa: E402

__all__ = ["STATE_COLORS", "figure_to_array", "save_figure"]
