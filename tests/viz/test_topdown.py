import numpy as np
import pytest

from dsg_env.geometry import AABB, yaw_pitch_pose
from dsg_env.sim.base import RoomInfo
from dsg_env.viz import STATE_COLORS, save_figure
from dsg_env.viz.topdown import pose_xy_yaw, topdown_figure
from tests.viz.conftest import box_window, color_fraction, data_to_pixel, read_png

ROOM = AABB([0.0, 0.0, 0.0], [5.0, 2.5, 2.5])


def _save_read(fig, tmp_path, name="map.png"):
    path = save_figure(fig, tmp_path / name, dpi=fig.dpi)
    return read_png(path)


def test_boxes_are_drawn_in_their_state_colours(small_graph, tmp_path):
    fig = topdown_figure(small_graph, room=ROOM, box_alpha=1.0, title="t")
    img = _save_read(fig, tmp_path)
    ax = fig.axes[0]
    for n in small_graph.nodes():
        win = box_window(ax, n.box, img.shape[0])
        assert color_fraction(img, *win, STATE_COLORS[n.state]) > 0.9, (n.id, n.state)
        for other in {"stable", "appeared", "missing"} - {n.state}:
            assert color_fraction(img, *win, STATE_COLORS[other]) < 0.01
    # outside every box and the room outline: white background
    r, c = data_to_pixel(ax, 1.75, 2.1, img.shape[0])
    assert (img[r - 2:r + 3, c - 2:c + 3] > 245).all()


def test_state_change_changes_the_box_colour(small_graph, tmp_path):
    before = _save_read(topdown_figure(small_graph, room=ROOM, box_alpha=1.0), tmp_path, "a.png")
    small_graph.update_node("Table|1", state="missing")
    fig = topdown_figure(small_graph, room=ROOM, box_alpha=1.0)
    after = _save_read(fig, tmp_path, "b.png")
    win = box_window(fig.axes[0], small_graph.node("Table|1").box, after.shape[0])
    assert color_fraction(before, *win, STATE_COLORS["stable"]) > 0.9
    assert color_fraction(after, *win, STATE_COLORS["missing"]) > 0.9


def test_edge_labels_merge_predicates_and_filter(small_graph):
    texts = [t.get_text() for t in topdown_figure(small_graph, room=ROOM).axes[0].texts]
    assert "above, on" in texts and "next to" in texts
    assert {"DiningTable", "Mug", "Chair"} <= set(texts)
    only_on = [t.get_text() for t in topdown_figure(small_graph, predicates=["on"]).axes[0].texts]
    assert "on" in only_on and "next to" not in only_on and "above, on" not in only_on
    texts = [t.get_text() for t in topdown_figure(small_graph, edge_labels=False, node_labels=False).axes[0].texts]
    # only the arrows (text-less annotations) are left: one per related (subject, object) pair
    assert texts == ["", ""]


def test_occupancy_agent_and_trajectory(small_graph, tmp_path):
    occ = np.zeros((50, 100), bool)  # 5 cm cells over 5 m x 2.5 m
    occ[40:50, 0:10] = True  # blocked corner at x in [0, 0.5), y in [2.0, 2.5)
    room = RoomInfo(kind="kitchen", bounds=ROOM, receptacles=[], occupancy=occ,
                    occupancy_origin=np.zeros(2), occupancy_resolution=0.05)
    pose = yaw_pitch_pose([1.75, 1.9, 1.5], 0.0, 30.0)
    traj = np.stack([yaw_pitch_pose([x, 2.1, 1.5], 0.0) for x in np.linspace(2.0, 4.5, 6)])
    fig = topdown_figure(small_graph, room=room, agent_pose=pose, trajectory=traj, box_alpha=1.0)
    img = _save_read(fig, tmp_path)
    ax = fig.axes[0]
    r, c = data_to_pixel(ax, 0.25, 2.25, img.shape[0])
    assert np.all(np.abs(img[r - 1:r + 2, c - 1:c + 2].astype(int) - 209) <= 3)  # blocked cell grey
    r, c = data_to_pixel(ax, 1.75, 1.9, img.shape[0])
    assert img[r - 1:r + 2, c - 1:c + 2].max() < 60  # black agent marker
    r, c = data_to_pixel(ax, 3.25, 2.1, img.shape[0])
    assert color_fraction(img, slice(r - 1, r + 2), slice(c - 1, c + 2), "#9467bd", tol=40) > 0.3  # path
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["stable", "appeared", "missing", "agent", "camera path"]


def test_pose_xy_yaw():
    assert pose_xy_yaw(yaw_pitch_pose([1.0, 2.0, 1.5], 90.0, 30.0)) == pytest.approx((1.0, 2.0, 90.0))
    assert pose_xy_yaw((3.0, 4.0, 45.0)) == (3.0, 4.0, 45.0)
    with pytest.raises(ValueError, match="4, 4"):
        pose_xy_yaw(np.eye(3))


@pytest.mark.parametrize("kw, err, msg", [
    (dict(trajectory=np.zeros((3, 5))), ValueError, "trajectory"),
    (dict(box_alpha=1.5), ValueError, "box_alpha"),
    (dict(occupancy=np.zeros(4, bool)), ValueError, "occupancy"),
    (dict(room="kitchen"), TypeError, "RoomInfo"),
])
def test_bad_input(small_graph, kw, err, msg):
    with pytest.raises(err, match=msg):
        topdown_figure(small_graph, **kw)
