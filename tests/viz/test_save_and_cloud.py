import os
import stat

import matplotlib.pyplot as plt
import numpy as np
import open3d as o3d
import pytest

from dsg_env.viz import figure_to_array, save_figure
from dsg_env.viz.cloud import object_colors, write_object_cloud_ply
from dsg_env.viz.common import STATE_COLORS, to_uint8_image


def test_save_figure_writes_png_atomically(tmp_path):
    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.imshow(np.full((4, 4, 3), [0, 255, 0], np.uint8))
    out = save_figure(fig, tmp_path / "sub" / "f.png", dpi=50)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(out.parent)) == ["f.png"]  # no temp file left behind
    assert stat.S_IMODE(out.stat().st_mode) & 0o044  # readable beyond the owner (umask 022)
    px = figure_to_array(fig)
    assert px.shape == (150, 200, 3)  # canvas at the figure dpi (100), not the save dpi and (np.all(px == [0, 255, 0], axis=-1)).mean() > 0.2
    with pytest.raises(ValueError, match=".png"):
        save_figure(fig, tmp_path / "f.jpg")
    with pytest.raises(TypeError, match="Figure"):
        save_figure(ax, tmp_path / "g.png")
    save_figure(fig, out, close=True)
    assert not plt.fignum_exists(fig.number)


def test_to_uint8_image():
    f = np.array([[[0.0, 0.5, 1.0]]], np.float32)
    np.testing.assert_array_equal(to_uint8_image(f), [[[0, 128, 255]]])
    assert to_uint8_image(np.zeros((2, 3))).shape == (2, 3, 3)
    with pytest.raises(ValueError, match="non-finite"):
        to_uint8_image(np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        to_uint8_image(np.zeros((2, 2, 5)))


def test_object_cloud_ply_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(30, 3))
    ids = ["Mug|1"] * 10 + ["Table|2"] * 15 + [7] * 5
    path = write_object_cloud_ply(tmp_path / "map.ply", pts, ids)
    assert sorted(os.listdir(tmp_path)) == ["map.ply"]
    pc = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(pc.points), pts, atol=1e-6)
    col = np.asarray(pc.colors)
    np.testing.assert_allclose(col, object_colors(ids), atol=1 / 255 + 1e-6)
    assert len({tuple(np.round(c, 3)) for c in col}) == 3  # one colour per object
    np.testing.assert_array_equal(object_colors(["Mug|1"]), object_colors(["Mug|1"]))
    by_state = write_object_cloud_ply(tmp_path / "state.ply", pts, ids, states={"Mug|1": "missing"})
    sc = np.asarray(o3d.io.read_point_cloud(str(by_state)).colors)
    red = np.array([0xD6, 0x27, 0x28]) / 255.0
    assert STATE_COLORS["missing"] == "#d62728"
    np.testing.assert_allclose(sc[:10], np.tile(red, (10, 1)), atol=1 / 255 + 1e-6)
    assert np.allclose(sc[10:], 0x7F / 255.0, atol=1 / 255 + 1e-6)  # unknown -> grey


@pytest.mark.parametrize("kw, msg", [
    (dict(points=np.zeros((3, 2)), object_ids=[1, 2, 3]), r"\[N, 3\]"),
    (dict(points=np.zeros((3, 3)), object_ids=[1, 2]), "one entry per point"),
    (dict(points=np.zeros((2, 3)), object_ids=[1, 2], colors=np.full((2, 3), 2.0)), r"\[0, 1\]"),
])
def test_object_cloud_bad_input(tmp_path, kw, msg):
    with pytest.raises(ValueError, match=msg):
        write_object_cloud_ply(tmp_path / "x.ply", **kw)
    with pytest.raises(ValueError, match=".ply"):
        write_object_cloud_ply(tmp_path / "x.pcd", np.zeros((1, 3)), [1])
