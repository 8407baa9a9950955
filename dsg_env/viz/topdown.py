"""Top-down map of a scene graph: room occupancy and bounds, object boxes coloured by state,
relation edges between centroids with predicate labels, and the agent pose / camera trajectory.

World frame z up (``dsg_env.geometry``): the map shows x to the right and y up, in metres.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np
from matplotlib import patches
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dsg_env.geometry import AABB
from dsg_env.graph.scene_graph import SceneGraph
from dsg_env.graph.state import NodeState
from dsg_env.sim.base import RoomInfo
from dsg_env.viz.common import STATE_COLORS, new_axes, state_color

__all__ = ["pose_xy_yaw", "topdown_figure"]


def pose_xy_yaw(pose) -> tuple[float, float, float]:
    """Map position and heading of a pose.

    Args:
        pose: ``[4, 4]`` camera-to-world matrix (OpenCV axes: the heading is the camera's forward
            z axis projected on the floor), or ``(x, y, yaw_deg)``.

    Returns:
        ``(x, y, yaw_deg)`` with yaw measured from +x towards +y.
    """
    p = np.asarray(pose, dtype=np.float64)
    if p.shape == (4, 4):
        fwd = p[:3, 2]
        return float(p[0, 3]), float(p[1, 3]), float(np.degrees(np.arctan2(fwd[1], fwd[0])))
    if p.shape == (3,):
        return float(p[0]), float(p[1]), float(p[2])
    raise ValueError(f"pose must be a [4, 4] camera-to-world matrix or (x, y, yaw_deg), got shape {p.shape}")


def _trajectory_xy(trajectory) -> np.ndarray:
    t = np.asarray(trajectory, dtype=np.float64)
    if t.ndim == 3 and t.shape[1:] == (4, 4):
        return t[:, :2, 3]
    if t.ndim == 2 and t.shape[1] in (2, 3):
        return t[:, :2]
    raise ValueError(f"trajectory must be [N, 4, 4] poses or [N, 2|3] positions, got shape {t.shape}")


def _node_xy(node) -> np.ndarray | None:
    if node.centroid is not None:
        return np.asarray(node.centroid, dtype=np.float64)[:2]
    if node.box is not None:
        return node.box.center[:2]
    return None


def topdown_figure(
    graph: SceneGraph | None = None,
    *,
    room: RoomInfo | AABB | None = None,
    occupancy: np.ndarray | None = None,
    occupancy_origin=(0.0, 0.0),
    occupancy_resolution: float = 0.05,
    agent_pose=None,
    trajectory=None,
    show_edges: bool = True,
    edge_labels: bool = True,
    predicates: Sequence[str] | None = None,
    node_labels: bool = True,
    box_alpha: float = 0.45,
    exclude_labels: Sequence[str] = ("Floor", "Wall", "Ceiling"),
    title: str = "",
    ax=None,
    figsize=(8.5, 7.0),
) -> Figure:
    """Draw the scene graph from above.

    Args:
        graph: the :class:`SceneGraph` (nodes with ``box`` / ``centroid`` / ``state``, edges with
            predicates). Nodes without a box are drawn as a dot at their centroid; nodes with neither
            are skipped.
        room: a :class:`~dsg_env.sim.base.RoomInfo` (its occupancy grid and bounds are drawn) or an
            :class:`AABB` of the room (outline only).
        occupancy: ``[rows, cols]`` bool grid, True where blocked (row ``i`` covers y from
            ``origin_y + i * res``); overrides the one in ``room``.
        occupancy_origin: world ``(x, y)`` of cell (0, 0)'s corner.
        occupancy_resolution: metres per cell.
        agent_pose: ``[4, 4]`` camera-to-world pose or ``(x, y, yaw_deg)``: a triangle and a heading arrow.
        trajectory: ``[N, 4, 4]`` camera poses or ``[N, 2|3]`` positions: a line with start / end marks.
        show_edges: draw relation edges as lines between centroids.
        edge_labels: write the predicates at the edge midpoints (several predicates between the
            same pair share one label).
        predicates: only these predicates (default: all).
        node_labels: write the node labels at the boxes.
        box_alpha: fill opacity of the boxes (outlines are opaque).
        exclude_labels: node labels left out of the map (structural elements by default).
        title: axes title.
        ax: draw into these axes instead of a new figure.
        figsize: size of a new figure.

    Returns:
        The matplotlib figure.
    """
    if not (0.0 <= float(box_alpha) <= 1.0):
        raise ValueError(f"box_alpha must be in [0, 1], got {box_alpha}")
    if float(occupancy_resolution) <= 0:
        raise ValueError(f"occupancy_resolution must be positive, got {occupancy_resolution}")
    fig, ax = new_axes(ax, figsize)
    bounds = None
    if isinstance(room, RoomInfo):
        bounds = room.bounds
        if occupancy is None:
            occupancy = room.occupancy
            occupancy_origin = room.occupancy_origin
            occupancy_resolution = room.occupancy_resolution
    elif isinstance(room, AABB):
        bounds = room
    elif room is not None:
        raise TypeError(f"room must be a RoomInfo or an AABB, got {type(room).__name__}")
    extent_pts = []
    if occupancy is not None:
        occ = np.asarray(occupancy, dtype=bool)
        if occ.ndim != 2:
            raise ValueError(f"occupancy must be a [rows, cols] grid, got shape {occ.shape}")
        ox, oy = (float(v) for v in np.asarray(occupancy_origin, dtype=np.float64).reshape(2))
        r = float(occupancy_resolution)
        ext = (ox, ox + occ.shape[1] * r, oy, oy + occ.shape[0] * r)
        # free cells white, blocked light grey
        ax.imshow(np.where(occ, 0.82, 1.0), cmap="gray", vmin=0.0, vmax=1.0, origin="lower", extent=ext,
                  interpolation="nearest", zorder=0)
        extent_pts += [(ext[0], ext[2]), (ext[1], ext[3])]
    if bounds is not None:
        ax.add_patch(patches.Rectangle(bounds.min[:2], *bounds.size[:2], fill=False, ec="black", lw=1.5, zorder=1))
        extent_pts += [tuple(bounds.min[:2]), tuple(bounds.max[:2])]

    centers: dict[str, np.ndarray] = {}
    states_seen = set()
    if graph is not None:
        skip = set(exclude_labels)
        # big footprints first, so objects standing on furniture are drawn over it
        nodes = sorted(graph.nodes(), key=lambda n: -float(np.prod(n.box.size[:2])) if n.box is not None else 0.0)
        for n in nodes:
            if n.label in skip:
                continue
            xy = _node_xy(n)
            if xy is None:
                continue
            centers[n.id] = xy
            col = state_color(n.state)
            states_seen.add(n.state)
            ls = "--" if n.state == NodeState.MISSING else "-"
            if n.box is not None:
                lo, size = n.box.min[:2], n.box.size[:2]
                ax.add_patch(patches.Rectangle(lo, size[0], size[1], fc=col, ec="none", alpha=float(box_alpha),
                                               zorder=2))
                ax.add_patch(patches.Rectangle(lo, size[0], size[1], fill=False, ec=col, lw=1.6, ls=ls, zorder=3))
                extent_pts += [tuple(n.box.min[:2]), tuple(n.box.max[:2])]
            else:
                ax.plot(xy[0], xy[1], "o", color=col, ms=6, zorder=3)
                extent_pts.append(tuple(xy))
            if node_labels:
                ax.text(xy[0], xy[1], n.label, fontsize=7, ha="center", va="center", zorder=6,
                        bbox=dict(facecolor="white", alpha=0.7, pad=0.6, lw=0))
        if show_edges:
            keep = None if predicates is None else set(predicates)
            pair_preds: dict[tuple[str, str], list[str]] = defaultdict(list)
            for s, p, o in graph.edges():
                if (keep is None or p in keep) and s in centers and o in centers:
                    pair_preds[(s, o)].append(p)
            for (s, o), preds in sorted(pair_preds.items()):
                a, b = centers[s], centers[o]
                ax.annotate("", xy=b, xytext=a, zorder=4,
                            arrowprops=dict(arrowstyle="-|>", color="#444444", lw=1.0, shrinkA=4, shrinkB=4))
                if edge_labels:
                    m = (a + b) / 2
                    ax.text(m[0], m[1], ", ".join(sorted(set(preds))), fontsize=6, color="#222222", ha="center",
                            va="center", style="italic", zorder=5,
                            bbox=dict(facecolor="#f5f5dc", alpha=0.8, pad=0.4, lw=0))

    if trajectory is not None:
        xy = _trajectory_xy(trajectory)
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], "-", color="#9467bd", lw=1.4, alpha=0.9, zorder=7)
            ax.plot(xy[:1, 0], xy[:1, 1], "s", color="#9467bd", ms=6, zorder=7)
            ax.plot(xy[-1:, 0], xy[-1:, 1], "o", color="#9467bd", ms=5, zorder=7)
            extent_pts += [tuple(p) for p in (xy.min(axis=0), xy.max(axis=0))]
    if agent_pose is not None:
        x, y, yaw = pose_xy_yaw(agent_pose)
        ax.plot(x, y, "^", color="black", ms=9, zorder=8)
        d = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw))]) * 0.45
        ax.annotate("", xy=(x + d[0], y + d[1]), xytext=(x, y), zorder=8,
                    arrowprops=dict(arrowstyle="->", color="black", lw=1.8))
        extent_pts += [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)]

    if extent_pts:
        e = np.asarray(extent_pts, dtype=np.float64)
        lo, hi = e.min(axis=0) - 0.1, e.max(axis=0) + 0.1
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    handles = [patches.Patch(fc=STATE_COLORS[s], ec=STATE_COLORS[s], label=s) for s in STATE_COLORS
               if s in states_seen]
    if agent_pose is not None:
        handles.append(Line2D([], [], marker="^", color="black", ls="none", label="agent"))
    if trajectory is not None:
        handles.append(Line2D([], [], color="#9467bd", label="camera path"))
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9,
                  borderaxespad=0.0)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig
