import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dsg_env import geometry as g


def test_intrinsics_from_fov_matches_ai2thor_convention():
    K = g.intrinsics_from_fov(300, 300, 90.0)
    assert K[0, 0] == pytest.approx(150.0)
    assert K[1, 1] == pytest.approx(150.0)
    assert (K[0, 2], K[1, 2]) == (150.0, 150.0)
    K2 = g.intrinsics_from_fov(320, 240, 60.0)
    assert K2[1, 1] == pytest.approx(120 / np.tan(np.deg2rad(30)))
    assert K2[0, 0] == K2[1, 1] and K2[0, 2] == 160 and K2[1, 2] == 120


@pytest.mark.parametrize("bad", [0.0, 180.0, -5.0, 200.0])
def test_intrinsics_rejects_bad_fov(bad):
    with pytest.raises(ValueError, match="field of view"):
        g.intrinsics_from_fov(100, 100, bad)


def test_intrinsics_rejects_bad_size():
    with pytest.raises(ValueError, match="positive"):
        g.intrinsics_from_fov(0, 100, 90)


def test_yaw_pitch_pose_axes():
    T = g.yaw_pitch_pose([1, 2, 1.5], yaw_deg=90, pitch_deg=0)
    g.check_rigid(T)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # forward +y
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image down is world down
    T = g.yaw_pitch_pose([0, 0, 1], yaw_deg=0, pitch_deg=30)
    assert T[2, 2] < 0  # looking down


def test_yaw_pitch_pose_has_the_bits_of_the_cross_product_form():
    # the written-out pose must equal the np.cross construction bit for bit (datasets store these
    # poses; their sha256 is checked across commits), signed zeros included
    for yaw in list(range(-360, 361, 15)) + [12.34, 271.5]:
        for pitch in (-60.0, -30.0, 0.0, 30.0, 60.0, 90.0, 7.7):
            T = g.yaw_pitch_pose([0.5, -1.0, 1.5], yaw, pitch)
            y, p = np.deg2rad(yaw), np.deg2rad(pitch)
            fwd = np.array([np.cos(y) * np.cos(p), np.sin(y) * np.cos(p), -np.sin(p)])
            right = np.array([np.sin(y), -np.cos(y), 0.0])
            ref = np.eye(4)
            ref[:3, 0], ref[:3, 1], ref[:3, 2], ref[:3, 3] = right, np.cross(fwd, right), fwd, [0.5, -1.0, 1.5]
            assert T.tobytes() == ref.tobytes(), (yaw, pitch)


def test_check_rigid_rejects_what_is_not_rigid():
    T = g.yaw_pitch_pose([1, 2, 1.5], 30.0, 20.0)
    assert g.check_rigid(T) is not None
    for bad, msg in ((np.diag([-1.0, 1.0, 1.0, 1.0]), "det"), (np.diag([1.001, 1.0, 1.0, 1.0]), "orthonormal")):
        with pytest.raises(ValueError, match=msg):
            g.check_rigid(bad)
    last = T.copy()
    last[3, 0] = 0.01
    with pytest.raises(ValueError, match="last row"):
        g.check_rigid(last)


@pytest.mark.parametrize("yaw, pitch", [(0.0, 0.0), (90.0, 30.0), (215.0, -30.0), (359.0, 60.0)])
def test_yaw_pitch_of_inverts_yaw_pitch_pose(yaw, pitch):
    pos, y, p = g.yaw_pitch_of(g.yaw_pitch_pose([1.0, -2.0, 1.5], yaw, pitch))
    np.testing.assert_allclose(pos, [1.0, -2.0, 1.5])
    assert y == pytest.approx(yaw) and p == pytest.approx(pitch)
    rolled = g.look_at([0, 0, 1], [1, 0, 1], up=(0.0, 1.0, 1.0))  # roll about the view axis
    with pytest.raises(ValueError, match="yaw-pitch"):
        g.yaw_pitch_of(rolled)


def test_look_at_matches_yaw_pitch():
    T1 = g.yaw_pitch_pose([0, 0, 1], 30.0, 20.0)
    fwd = T1[:3, 2]
    T2 = g.look_at([0, 0, 1], np.array([0, 0, 1]) + fwd)
    np.testing.assert_allclose(T1, T2, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    yaw=st.floats(-180, 180), pitch=st.floats(-60, 60),
    x=st.floats(-5, 5), y=st.floats(-5, 5), z=st.floats(0.2, 2.5),
)
def test_backproject_project_round_trip(yaw, pitch, x, y, z):
    rng = np.random.default_rng(0)
    H, W = 24, 32
    K = g.intrinsics_from_fov(W, H, 70)
    T = g.yaw_pitch_pose([x, y, z], yaw, pitch)
    depth = rng.uniform(0.5, 4.0, (H, W)).astype(np.float32)
    depth[0, 0] = 0.0
    pts, pix = g.backproject(depth, K, T, return_pixels=True)
    assert len(pts) == H * W - 1
    uv, zz = g.project(pts, K, T)
    np.testing.assert_allclose(uv[:, 0], pix[:, 1] + 0.5, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], pix[:, 0] + 0.5, atol=1e-6)
    np.testing.assert_allclose(zz, depth[pix[:, 0], pix[:, 1]], rtol=1e-6)


def test_backproject_mask_and_stride():
    K = g.intrinsics_from_fov(8, 6, 90)
    depth = np.ones((6, 8), np.float32)
    mask = np.zeros((6, 8), bool)
    mask[2:4, 2:6] = True
    assert len(g.backproject(depth, K, np.eye(4), mask=mask)) == 8
    assert len(g.backproject(depth, K, np.eye(4), stride=2)) == 12
    with pytest.raises(ValueError, match="mask shape"):
        g.backproject(depth, K, np.eye(4), mask=np.ones((3, 3), bool))


def test_world_camera_round_trip():
    rng = np.random.default_rng(1)
    T = g.yaw_pitch_pose([1, -2, 1.2], 47, 12)
    p = rng.normal(size=(20, 3))
    np.testing.assert_allclose(g.camera_to_world(g.world_to_camera(p, T), T), p, atol=1e-12)
    np.testing.assert_allclose(g.invert_pose(g.invert_pose(T)), T, atol=1e-12)


def test_points_behind_camera_are_nan():
    uv, z = g.project(np.array([[0, 0, -1.0], [0, 0, 2.0]]), g.intrinsics_from_fov(10, 10, 90), np.eye(4))
    assert np.isnan(uv[0]).all() and z[0] < 0
    np.testing.assert_allclose(uv[1], [5, 5])


def test_unity_world_round_trip():
    p = {"x": 0.5, "y": 0.9, "z": -1.25}
    w = g.unity_to_world(p)
    np.testing.assert_allclose(w, [0.5, -1.25, 0.9])
    np.testing.assert_allclose(g.world_to_unity(w), [0.5, 0.9, -1.25])
    arr = np.arange(12.0).reshape(4, 3)
    np.testing.assert_allclose(g.world_to_unity(g.unity_to_world(arr)), arr)


def test_check_rigid_errors():
    with pytest.raises(ValueError, match="4x4"):
        g.check_rigid(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(ValueError, match="rigid"):
        g.check_rigid(bad)
    bad = np.eye(4)
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        g.check_rigid(bad)


def test_aabb_and_iou():
    a = g.AABB([0, 0, 0], [1, 1, 1])
    b = g.AABB([0.5, 0, 0], [1.5, 1, 1])
    assert g.box_iou_3d(a, a) == pytest.approx(1.0)
    assert g.box_iou_3d(a, b) == pytest.approx(0.5 / 1.5)
    assert g.box_iou_3d(a, g.AABB([2, 2, 2], [3, 3, 3])) == 0.0
    c = g.AABB.from_center_size([1, 1, 1], [2, 2, 2])
    np.testing.assert_allclose(c.min, [0, 0, 0])
    assert c.volume == pytest.approx(8)
    assert c.corners().shape == (8, 3)
    c2 = g.AABB.from_dict(c.to_dict())
    np.testing.assert_allclose([c2.min, c2.max], [c.min, c.max])
    assert a.contains(np.array([[0.5, 0.5, 0.5], [2, 0, 0]])).tolist() == [True, False]
    with pytest.raises(ValueError, match="below min"):
        g.AABB([1, 1, 1], [0, 0, 0])


def test_box_iou_matrix_symmetry_and_aabb_from_points():
    rng = np.random.default_rng(2)
    lo = rng.uniform(0, 1, (5, 3))
    hi = lo + rng.uniform(0.1, 1, (5, 3))
    M = g.box_iou_matrix(lo, hi, lo, hi)
    np.testing.assert_allclose(M, M.T)
    np.testing.assert_allclose(np.diag(M), 1.0)
    pts = rng.normal(size=(50, 3))
    box = g.aabb_from_points(pts)
    assert box.contains(pts).all()
    with pytest.raises(ValueError, match="zero points"):
        g.aabb_from_points(np.zeros((0, 3)))


def test_frame_validate_messages():
    K = g.intrinsics_from_fov(4, 3, 90)
    f = g.Frame(np.zeros((3, 4, 3), np.uint8), np.ones((3, 4), np.float32), K, np.eye(4), index=7)
    f.validate()
    f.depth[0, 0] = np.nan
    with pytest.raises(ValueError, match="frame 7: depth contains NaN"):
        f.validate()
    f2 = g.Frame(np.zeros((3, 4, 3), np.uint8), np.ones((2, 4), np.float32), K, np.eye(4))
    with pytest.raises(ValueError, match="does not match"):
        f2.validate()
