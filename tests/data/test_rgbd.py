"""Posed RGB-D folder reader on small sequences written here: formats, pairing, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dsg_env.data.io import DataError, save_npy_atomic, write_depth_png_atomic, write_png_atomic
from dsg_env.data.rgbd import RGBDFolder, RGBDFolderConfig, read_poses
from dsg_env.geometry import backproject, yaw_pitch_pose

W, H = 32, 24
FX, FY, CX, CY = 30.0, 30.0, 15.5, 11.5  # OpenCV convention, as a user's file would hold
K_OURS = np.array([[FX, 0, CX + 0.5], [0, FY, CY + 0.5], [0, 0, 1]])
WALL_X = 3.0


def poses(n: int) -> list[np.ndarray]:
    return [yaw_pitch_pose([0.2 * i, 0.1 * i, 1.2], yaw_deg=-10.0 + 7.0 * i, pitch_deg=5.0 * i) for i in range(n)]


def wall_depth(T: np.ndarray) -> np.ndarray:
    """Planar depth of the wall x = WALL_X seen from ``T`` (dsg-env pixel-centre convention)."""
    c, r = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays_c = np.stack([(c - K_OURS[0, 2]) / FX, (r - K_OURS[1, 2]) / FY, np.ones_like(c)], -1)
    rays_w = rays_c @ T[:3, :3].T
    return ((WALL_X - T[0, 3]) / rays_w[..., 0]).astype(np.float32)


def tum_line(t: float, T: np.ndarray) -> str:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return f"{t:.6f} " + " ".join(f"{v:.9f}" for v in [*T[:3, 3], *q])


def write_seq(root, n=4, pose_format="tum", depth_ext=".png", intr="json", names=None, depth_scale=1000.0):
    Ts = poses(n)
    names = names or [f"{i:05d}" for i in range(n)]
    rng = np.random.default_rng(0)
    for name, T in zip(names, Ts):
        write_png_atomic(root / "rgb" / f"{name}.png", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        d = wall_depth(T)
        if depth_ext == ".npy":
            save_npy_atomic(root / "depth" / f"{name}.npy", d)
        else:
            write_depth_png_atomic(root / "depth" / f"{name}.png", d, scale=depth_scale)
    if pose_format == "tum":
        (root / "poses.txt").write_text("# timestamp tx ty tz qx qy qz qw\n" + "\n".join(
            tum_line(i * 0.1, T) for i, T in enumerate(Ts)) + "\n")
    elif pose_format == "matrix":
        (root / "poses.txt").write_text("\n".join(" ".join(f"{v:.12f}" for v in T.ravel()) for T in Ts) + "\n")
    else:
        for name, T in zip(names, Ts):
            (root / "poses").mkdir(exist_ok=True)
            np.savetxt(root / "poses" / f"{name}.txt", T)
    if intr == "json":
        (root / "intrinsics.json").write_text(json.dumps({"fx": FX, "fy": FY, "cx": CX, "cy": CY, "width": W,
                                                          "height": H, "depth_scale": depth_scale}))
    else:
        (root / "intrinsics.txt").write_text(f"{FX} {FY} {CX} {CY}\n")
    return Ts


@pytest.mark.parametrize("pose_format", ["tum", "matrix", "dir"])
def test_frames_are_posed_consistently(tmp_path, pose_format):
    Ts = write_seq(tmp_path, pose_format=pose_format)
    cfg = RGBDFolderConfig(poses="poses" if pose_format == "dir" else "poses.txt")
    seq = RGBDFolder(tmp_path, cfg)
    assert len(seq) == 4
    for i, f in enumerate(seq):
        np.testing.assert_allclose(f.T_wc, Ts[i], atol=1e-7)
        np.testing.assert_allclose(f.K, K_OURS)
        assert f.rgb.shape == (H, W, 3) and f.depth.dtype == np.float32 and f.index == i
        pts = backproject(f.depth, f.K, f.T_wc)
        assert len(pts) == W * H
        # every frame sees the same wall at x = 3 in the world frame (mm quantisation of depth)
        np.testing.assert_allclose(pts[:, 0], WALL_X, atol=3e-3)


def test_npy_depth_txt_intrinsics_and_stride(tmp_path):
    write_seq(tmp_path, n=5, depth_ext=".npy", intr="txt")
    seq = RGBDFolder(tmp_path, RGBDFolderConfig(intrinsics="intrinsics.txt", depth_scale=1.0, stride=2))
    assert len(seq) == 3 and seq.indices == [0, 2, 4]
    f = seq.frame(1)
    assert f.index == 2
    np.testing.assert_allclose(f.depth, wall_depth(poses(5)[2]), rtol=1e-6)
    with pytest.raises(IndexError, match="frame 3 out of range for 3 frames"):
        seq.frame(3)


def test_tum_timestamp_association(tmp_path):
    # colour at 10 Hz, depth 5 ms later, poses at 20 Hz: associated by nearest timestamps
    Ts = poses(4)
    for i, T in enumerate(Ts):
        write_png_atomic(tmp_path / "rgb" / f"{1.0 + 0.1 * i:.6f}.png", np.zeros((H, W, 3), np.uint8))
        write_depth_png_atomic(tmp_path / "depth" / f"{1.005 + 0.1 * i:.6f}.png", wall_depth(T), scale=5000)
    write_depth_png_atomic(tmp_path / "depth" / "1.350000.png", np.ones((H, W)), scale=5000)  # extra depth
    lines = []
    for i in range(8):
        t = 1.0 + 0.05 * i
        T = Ts[i // 2] if i % 2 == 0 else yaw_pitch_pose([9, 9, 9], 0.0)
        lines.append(tum_line(t, T))
    (tmp_path / "groundtruth.txt").write_text("\n".join(lines))
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": FX, "fy": FY, "cx": CX, "cy": CY}))
    seq = RGBDFolder(tmp_path, RGBDFolderConfig(poses="groundtruth.txt", depth_scale=5000))
    assert len(seq) == 4
    for i, f in enumerate(seq):
        np.testing.assert_allclose(f.T_wc, Ts[i], atol=1e-7)
        assert f.meta["timestamp"] == pytest.approx(1.0 + 0.1 * i)
        np.testing.assert_allclose(backproject(f.depth, f.K, f.T_wc)[:, 0], WALL_X, atol=2e-3)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def test_missing_frame_is_named(tmp_path):
    write_seq(tmp_path)
    (tmp_path / "depth" / "00002.png").unlink()
    with pytest.raises(DataError, match=r"4 colour but 3 depth images; frames without a partner \(missing files\): \['00002'\]"):
        RGBDFolder(tmp_path)


def test_too_few_poses(tmp_path):
    write_seq(tmp_path, pose_format="matrix")
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    (tmp_path / "poses.txt").write_text("\n".join(lines[:3]))
    with pytest.raises(DataError, match=r"poses\.txt: 3 poses for 4 frames"):
        RGBDFolder(tmp_path)


def test_wrong_size_depth(tmp_path):
    write_seq(tmp_path)
    write_depth_png_atomic(tmp_path / "depth" / "00001.png", np.ones((H // 2, W // 2)))
    seq = RGBDFolder(tmp_path)
    seq.frame(0)
    with pytest.raises(DataError, match=r"depth/00001\.png: depth image is 16x12 but its colour image 00001\.png is 32x24"):
        seq.frame(1)


def test_non_rigid_and_nan_poses(tmp_path):
    write_seq(tmp_path, pose_format="matrix")
    lines = (tmp_path / "poses.txt").read_text().splitlines()
    T = np.eye(4)
    T[0, 0] = 1.3  # a scale, not a rotation
    lines[2] = " ".join(map(str, T.ravel()))
    (tmp_path / "poses.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"poses\.txt:3 is not a rigid transform"):
        RGBDFolder(tmp_path)
    lines[2] = " ".join(["nan"] * 16)
    (tmp_path / "poses.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"poses\.txt:3 contains NaN"):
        RGBDFolder(tmp_path)
    (tmp_path / "poses.txt").write_text("0 1 2 3 0 0 0 2\n")
    with pytest.raises(DataError, match=r"poses\.txt:1: quaternion is not unit length"):
        read_poses(tmp_path / "poses.txt")
    (tmp_path / "poses.txt").write_text("1 2 3\n")
    with pytest.raises(DataError, match="cannot tell the pose format"):
        read_poses(tmp_path / "poses.txt")


def test_nan_depth_and_corrupt_intrinsics(tmp_path):
    write_seq(tmp_path, depth_ext=".npy")
    d = np.load(tmp_path / "depth" / "00003.npy")
    d[1, 1] = np.nan
    np.save(tmp_path / "depth" / "00003.npy", d)
    seq = RGBDFolder(tmp_path, RGBDFolderConfig(depth_scale=1.0))
    with pytest.raises(DataError, match=r"00003\.npy: depth contains NaN"):
        seq.frame(3)
    (tmp_path / "intrinsics.json").write_text('{"fx": 30, "fy": 30, "cx": ')
    with pytest.raises(DataError, match=r"intrinsics\.json: corrupt JSON"):
        RGBDFolder(tmp_path)
    (tmp_path / "intrinsics.json").write_text('{"fx": 30, "fy": 30}')
    with pytest.raises(DataError, match=r"intrinsics\.json: intrinsics need fx, fy, cx, cy"):
        RGBDFolder(tmp_path)
    (tmp_path / "intrinsics.json").write_text(json.dumps({"fx": 30, "fy": 30, "cx": 15, "cy": 11,
                                                          "width": 64, "height": 48}))
    with pytest.raises(DataError, match="image is 32x24 but the intrinsics say 64x48"):
        RGBDFolder(tmp_path, RGBDFolderConfig(depth_scale=1.0)).frame(0)


def test_missing_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match="RGB-D folder not found"):
        RGBDFolder(tmp_path / "nope")
    (tmp_path / "rgb").mkdir()
    with pytest.raises(DataError, match="no colour images"):
        RGBDFolder(tmp_path)
