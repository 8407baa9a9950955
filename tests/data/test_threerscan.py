"""3RScan reader on a tiny sample written here in the dataset's own format.

The sample: a reference scan and one rescan whose frame is rotated 30 deg about z and shifted
(0.5, -0.2, 0) m; in the rescan the chair was moved rigidly, the lamp removed, the curtain changed
non-rigidly and a box appeared. Every camera looks at a wall at world x = 3, so back-projected
depth lands on that wall only when the alignment (column-major, mm) and intrinsics are read right.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from dsg_env.data.io import DataError
from dsg_env.data.threerscan import ThreeRScan, ThreeRScanConfig, parse_info, transform_from_json
from dsg_env.geometry import AABB, backproject, invert_pose, yaw_pitch_pose

REF, RESCAN = "ref-0000-aaaa", "rescan-0001-bbbb"
CW, CH, DW, DH = 64, 48, 32, 24
FXC, CXC, CYC = 50.0, 31.5, 23.5  # colour calibration (3RScan: pixel centres at integers)
WALL_X = 3.0
N_FRAMES = 3


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


T_ALIGN = rot_z(30.0)
T_ALIGN[:3, 3] = [0.5, -0.2, 0.0]  # rescan -> reference, metres
CHAIR_MOVE = np.eye(4)
CHAIR_MOVE[:3, 3] = [1.0, 0.5, 0.0]  # reference -> rescan placement of the chair, reference frame

# instance id -> (label, world centre, size)
REF_OBJECTS = {
    1: ("floor", [1.0, 0.0, -0.01], [6.0, 6.0, 0.02]),
    2: ("table", [1.5, 0.0, 0.4], [1.2, 0.8, 0.8]),
    3: ("chair", [0.5, 1.0, 0.45], [0.5, 0.5, 0.9]),
    4: ("lamp", [2.0, -1.0, 0.9], [0.3, 0.3, 0.4]),
    5: ("curtain", [2.9, 0.0, 1.2], [0.1, 2.0, 2.0]),
    6: ("plant", [2.0, 0.6, 1.0], [0.3, 0.3, 0.4]),
}
NEW_BOX = (7, "box", [0.0, -1.5, 0.15], [0.4, 0.4, 0.3])


def world_poses() -> list[np.ndarray]:
    return [yaw_pitch_pose([0.3 * i, 0.2 - 0.1 * i, 1.4], yaw_deg=-15.0 + 12.0 * i, pitch_deg=10.0)
            for i in range(N_FRAMES)]


def wall_depth(T_wc: np.ndarray, K: np.ndarray, w: int, h: int) -> np.ndarray:
    c, r = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(c - K[0, 2]) / K[0, 0], (r - K[1, 2]) / K[1, 1], np.ones_like(c)], -1) @ T_wc[:3, :3].T
    return (WALL_X - T_wc[0, 3]) / rays[..., 0]


def obb(center_w, size, T_world_to_scan) -> dict:
    """3RScan obb of a world-axis-aligned box, expressed in a scan's own frame."""
    R = T_world_to_scan[:3, :3]
    c = R @ np.asarray(center_w) + T_world_to_scan[:3, 3]
    axes = (R @ np.eye(3)).T  # rows: the world x, y, z axes in scan coordinates
    return {"centroid": c.tolist(), "axesLengths": list(size), "normalizedAxes": axes.ravel().tolist()}


def k_depth_ours() -> np.ndarray:
    s = DW / CW
    return np.array([[FXC * s, 0, (CXC + 0.5) * s], [0, FXC * s, (CYC + 0.5) * s], [0, 0, 1]])


def write_scan(root: Path, scan_id: str, objects: dict, T_world_to_scan: np.ndarray, depth_intrinsic=True):
    d = root / scan_id
    seq = d / "sequence"
    seq.mkdir(parents=True)
    groups = [{"id": i, "objectId": i, "label": lab, "segments": [i * 10], "obb": obb(c, s, T_world_to_scan)}
              for i, (lab, c, s) in objects.items()]
    (d / "semseg.v2.json").write_text(json.dumps({"scan_id": scan_id, "segGroups": groups}))
    Kc = [FXC, 0, CXC, 0, 0, FXC, CYC, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    s = DW / CW
    Kd = [FXC * s, 0, (CXC + 0.5) * s - 0.5, 0, 0, FXC * s, (CYC + 0.5) * s - 0.5, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    info = [
        "m_versionNumber = 4",
        "m_sensorName = StructureSensor (calibrated)",
        f"m_colorWidth = {CW}",
        f"m_colorHeight = {CH}",
        f"m_depthWidth = {DW}",
        f"m_depthHeight = {DH}",
        "m_depthShift = 1000",
        "m_calibrationColorIntrinsic = " + " ".join(map(str, Kc)),
        "m_calibrationColorExtrinsic = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",
    ]
    if depth_intrinsic:
        info.append("m_calibrationDepthIntrinsic = " + " ".join(map(str, Kd)))
    info.append(f"m_frames.size = {N_FRAMES}")
    (seq / "_info.txt").write_text("\n".join(info) + "\n")
    rng = np.random.default_rng(len(scan_id))
    for i, Tw in enumerate(world_poses()):
        pose_scan = T_world_to_scan @ Tw  # the camera in the scan's own frame
        np.savetxt(seq / f"frame-{i:06d}.pose.txt", pose_scan, fmt="%.9f")
        depth_mm = np.rint(wall_depth(Tw, k_depth_ours(), DW, DH) * 1000).astype(np.uint16)
        assert cv2.imwrite(str(seq / f"frame-{i:06d}.depth.pgm"), depth_mm)
        bgr = rng.integers(0, 255, (CH, CW, 3), dtype=np.uint8)
        assert cv2.imwrite(str(seq / f"frame-{i:06d}.color.jpg"), bgr)


def col_major_mm(T: np.ndarray) -> list[float]:
    T = T.copy()
    T[:3, 3] *= 1000.0
    return T.ravel(order="F").tolist()


def write_sample(root: Path, depth_intrinsic=True) -> Path:
    write_scan(root, REF, REF_OBJECTS, np.eye(4), depth_intrinsic)
    moved_center = (CHAIR_MOVE @ np.r_[REF_OBJECTS[3][1], 1.0])[:3]
    res_objects = {i: v for i, v in REF_OBJECTS.items() if i != 4}
    res_objects[3] = ("chair", moved_center.tolist(), REF_OBJECTS[3][2])
    res_objects[5] = ("curtain", [2.9, 0.0, 1.2], [0.3, 2.0, 2.0])  # non-rigid: drawn differently
    res_objects[NEW_BOX[0]] = NEW_BOX[1:]
    write_scan(root, RESCAN, res_objects, invert_pose(T_ALIGN), depth_intrinsic)
    meta = [{
        "reference": REF, "type": "train", "ambiguity": [],
        "scans": [{"reference": RESCAN, "transform": col_major_mm(T_ALIGN),
                   "rigid": [{"instance_reference": 3, "instance_rescan": 3, "symmetry": 0,
                              "transform": col_major_mm(CHAIR_MOVE)}],
                   "removed": [4], "nonrigid": [5]}],
    }]
    (root / "3RScan.json").write_text(json.dumps(meta))
    objects = {"scans": [{"scan": sid, "objects": [{"id": str(i), "global_id": str(100 + i), "label": lab,
                                                    "attributes": {"color": ["white"]}}
                                                   for i, (lab, _, _) in objs.items()]}
                         for sid, objs in ((REF, REF_OBJECTS), (RESCAN, res_objects))]}
    (root / "objects.json").write_text(json.dumps(objects))
    rels = {"scans": [
        {"scan": REF, "relationships": [[4, 2, 1, "standing on"], [6, 2, 7, "close by"], [3, 2, 2, "left"]]},
        {"scan": RESCAN, "relationships": [[7, 1, 1, "standing on"], [3, 1, 1, "standing on"],
                                           [6, 2, 7, "close by"]]},
    ]}
    (root / "relationships.json").write_text(json.dumps(rels))
    return root


@pytest.fixture
def sample(tmp_path) -> Path:
    return write_sample(tmp_path / "3RScan")


def test_metadata_and_transform_conventions(sample):
    ds = ThreeRScan(sample)
    assert ds.references() == [REF] and ds.rescans(REF) == [RESCAN] and ds.pairs() == [(REF, RESCAN)]
    ch = ds.change(RESCAN)
    np.testing.assert_allclose(ch.T_rescan_to_ref, T_ALIGN, atol=1e-12)  # column-major, mm -> m
    assert ch.removed == [4] and ch.nonrigid == [5] and list(ch.rigid) == [3]
    np.testing.assert_allclose(ch.rigid[3][1], CHAIR_MOVE)
    # the same matrix written row-major is refused (the translation lands in the last row)
    row_major = np.asarray(col_major_mm(T_ALIGN)).reshape(4, 4, order="F").ravel()
    with pytest.raises(DataError, match=r"last row must be \[0, 0, 0, 1\]"):
        transform_from_json(row_major, "mm")
    info = parse_info((sample / REF / "sequence" / "_info.txt").read_text())
    assert info["m_depthWidth"] == DW and info["m_frames.size"] == N_FRAMES
    assert info["m_sensorName"] == "StructureSensor (calibrated)"


@pytest.mark.parametrize("depth_intrinsic", [True, False])
def test_frames_land_on_the_wall_in_the_reference_frame(tmp_path, depth_intrinsic):
    ds = ThreeRScan(write_sample(tmp_path / "d", depth_intrinsic=depth_intrinsic))
    pair = ds.pair(RESCAN)
    for scan in (pair.reference, pair.rescan):
        frames = list(scan.frames())
        assert [f.index for f in frames] == list(range(N_FRAMES))
        for f, Tw in zip(frames, world_poses()):
            assert f.rgb.shape == (DH, DW, 3) and f.depth.shape == (DH, DW)
            np.testing.assert_allclose(f.K, k_depth_ours(), atol=1e-9)
            np.testing.assert_allclose(f.T_wc, Tw, atol=1e-6)
            pts = backproject(f.depth, f.K, f.T_wc)
            assert len(pts) == DW * DH
            np.testing.assert_allclose(pts[:, 0], WALL_X, atol=4e-3)
            assert f.meta["scan"] == scan.scan_id and f.meta["stage"] == scan.stage


def test_color_resolution_and_stride(sample):
    ds = ThreeRScan(sample, ThreeRScanConfig(resolution="color", stride=2))
    frames = list(ds.scan(RESCAN).frames())
    assert [f.index for f in frames] == [0, 2]
    f = frames[0]
    assert f.rgb.shape == (CH, CW, 3) and f.depth.shape == (CH, CW)
    np.testing.assert_allclose(f.K, [[FXC, 0, CXC + 0.5], [0, FXC, CYC + 0.5], [0, 0, 1]])
    np.testing.assert_allclose(backproject(f.depth, f.K, f.T_wc)[:, 0], WALL_X, atol=0.05)  # nearest upsampling


def test_zipped_sequence_reads_the_same(sample):
    ds = ThreeRScan(sample)
    before = ds.scan(RESCAN).frame(1)
    seq = sample / RESCAN / "sequence"
    with zipfile.ZipFile(sample / RESCAN / "sequence.zip", "w") as z:
        for p in sorted(seq.iterdir()):
            z.write(p, f"sequence/{p.name}")
    shutil.rmtree(seq)
    after = ThreeRScan(sample).scan(RESCAN).frame(1)
    np.testing.assert_array_equal(after.rgb, before.rgb)
    np.testing.assert_array_equal(after.depth, before.depth)
    np.testing.assert_allclose(after.T_wc, before.T_wc)
    assert "sequence.zip:sequence/frame-000001.color.jpg" in after.meta["file"]


def box_of(i: int, center=None) -> AABB:
    _, c, s = REF_OBJECTS[i]
    return AABB.from_center_size(c if center is None else center, s)


def test_reference_graph(sample):
    g = ThreeRScan(sample).pair(RESCAN).reference_graph()
    assert g.stages == ["reference"]
    assert sorted(n.id for n in g.nodes()) == sorted(f"{lab}|{i}" for i, (lab, _, _) in REF_OBJECTS.items())
    assert {n.state for n in g.nodes()} == {"stable"}
    t = g.node("table|2")
    np.testing.assert_allclose(t.box.min, box_of(2).min, atol=1e-9)
    assert t.attrs["global_id"] == 102 and t.attrs["attributes"] == {"color": ["white"]}
    assert g.edges() == [("lamp|4", "on", "table|2"), ("plant|6", "next to", "table|2")]  # "left" unmapped
    assert g.meta["unmapped_relations"]["reference"] == 1


def test_rescan_graph_maps_changes_to_states(sample):
    g = ThreeRScan(sample).pair(RESCAN).rescan_graph()
    assert g.stages == ["reference", "rescan"]
    st = {n.id: n.state for n in g.nodes()}
    assert st == {"floor|1": "stable", "table|2": "stable", "chair|3": "missing", "chair|3|rescan": "appeared",
                  "lamp|4": "missing", "curtain|5": "stable", "plant|6": "stable", "box|7|rescan": "appeared"}
    # the rigid move: missing at the old place, the appeared twin at the new one
    old, new = g.node("chair|3"), g.node("chair|3|rescan")
    np.testing.assert_allclose(old.box.min, box_of(3).min, atol=1e-9)
    np.testing.assert_allclose(new.centroid, np.add(REF_OBJECTS[3][1], [1.0, 0.5, 0.0]), atol=1e-9)
    np.testing.assert_allclose(new.box.size, box_of(3).size, atol=1e-9)  # rescan obb rotated back: axis aligned
    assert old.attrs["twin"] == "chair|3|rescan" and new.attrs["twin"] == "chair|3"
    # stable objects: rescan boxes, transformed back into the reference frame, match the reference
    np.testing.assert_allclose(g.node("plant|6").box.min, box_of(6).min, atol=1e-9)
    assert g.node("curtain|5").attrs["nonrigid"] is True
    np.testing.assert_allclose(g.node("curtain|5").box.size, [0.3, 2.0, 2.0], atol=1e-9)
    assert g.node("lamp|4").attrs["change"] == "removed"
    np.testing.assert_allclose(g.node("box|7|rescan").centroid, NEW_BOX[2], atol=1e-9)
    # per-stage history
    assert g.history["reference"]["chair|3"] == "stable" and g.history["rescan"]["chair|3"] == "missing"
    assert g.node_history("box|7|rescan") == [("rescan", "appeared")]
    # rescan relations only, on the rescan's nodes
    assert g.edges() == [("box|7|rescan", "on", "floor|1"), ("chair|3|rescan", "on", "floor|1"),
                         ("plant|6", "next to", "table|2")]
    # the ground truth round-trips through the scene-graph file
    from dsg_env.graph import SceneGraph

    assert SceneGraph.from_json(json.loads(json.dumps(g.to_json()))).to_json() == g.to_json()


def test_rigid_fallback_without_rescan_annotation(sample):
    p = sample / RESCAN / "semseg.v2.json"
    d = json.loads(p.read_text())
    d["segGroups"] = [s for s in d["segGroups"] if s["objectId"] != 3]
    p.write_text(json.dumps(d))
    g = ThreeRScan(sample).pair(RESCAN).rescan_graph()
    np.testing.assert_allclose(g.node("chair|3|rescan").centroid,
                               np.add(REF_OBJECTS[3][1], [1.0, 0.5, 0.0]), atol=1e-9)


def test_exclude_labels(sample):
    g = ThreeRScan(sample, ThreeRScanConfig(exclude_labels=("floor",))).pair(RESCAN).rescan_graph()
    assert "floor|1" not in g and g.edges() == [("plant|6", "next to", "table|2")]


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def test_missing_frame_file(sample):
    (sample / REF / "sequence" / "frame-000001.depth.pgm").unlink()
    scan = ThreeRScan(sample).scan(REF)
    scan.frame(0)
    with pytest.raises(FileNotFoundError, match=r"depth image missing: .*frame-000001\.depth\.pgm"):
        list(scan.frames())


def test_depth_of_the_wrong_size(sample):
    cv2.imwrite(str(sample / REF / "sequence" / "frame-000002.depth.pgm"), np.ones((DH + 2, DW), np.uint16))
    with pytest.raises(DataError, match=r"frame-000002\.depth\.pgm: depth image is 32x26, but _info\.txt says "
                                        r"m_depthWidth x m_depthHeight = 32x24"):
        ThreeRScan(sample).scan(REF).frame(2)
    cv2.imwrite(str(sample / REF / "sequence" / "frame-000002.depth.pgm"), np.ones((DH, DW), np.uint8))
    with pytest.raises(DataError, match="depth must be a 16-bit image"):
        ThreeRScan(sample).scan(REF).frame(2)


def test_non_rigid_and_nan_poses(sample):
    pose = sample / RESCAN / "sequence" / "frame-000001.pose.txt"
    T = np.loadtxt(pose)
    np.savetxt(pose, T * np.array([[2.0], [1], [1], [1]]))  # scaled rotation rows
    scan = ThreeRScan(sample).scan(RESCAN)
    with pytest.raises(DataError, match=r"frame-000001\.pose\.txt is not a rigid transform"):
        scan.frame(1)
    np.savetxt(pose, np.full((4, 4), np.nan))
    with pytest.raises(DataError, match=r"frame-000001\.pose\.txt contains NaN"):
        scan.frame(1)
    skip = ThreeRScan(sample, ThreeRScanConfig(invalid_pose="skip")).scan(RESCAN)
    assert [f.index for f in skip.frames()] == [0, 2]
    pose.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DataError, match=r"pose must be 16 numbers \(4x4\), got 6"):
        scan.frame(1)


def test_corrupt_json_files(sample):
    (sample / "3RScan.json").write_text('[{"reference": "x", ')
    with pytest.raises(DataError, match=r"3RScan\.json: corrupt JSON"):
        ThreeRScan(sample)
    write_sample(sample.parent / "b")
    b = sample.parent / "b"
    (b / RESCAN / "semseg.v2.json").write_text("{not json")
    pair = ThreeRScan(b).pair(RESCAN)
    with pytest.raises(DataError, match=r"rescan-0001-bbbb/semseg\.v2\.json: corrupt JSON"):
        pair.rescan_graph()
    (b / "relationships.json").write_text('{"scans": [{"scan": 1, "relationships": [[1, 2]]}]}')
    with pytest.raises(DataError, match=r"relationships\.json: malformed relationships file"):
        ThreeRScan(b).pair(RESCAN).reference_graph()


def test_bad_alignment_and_annotations(sample):
    meta = json.loads((sample / "3RScan.json").read_text())
    meta[0]["scans"][0]["transform"] = [2.0] + [0.0] * 4 + [1.0] + [0.0] * 4 + [1.0] + [0.0] * 4 + [1.0]
    (sample / "3RScan.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match=rf"3RScan\.json: rescan {RESCAN} transform is not a rigid transform"):
        ThreeRScan(sample)
    meta[0]["scans"][0]["transform"] = [1.0] * 15
    (sample / "3RScan.json").write_text(json.dumps(meta))
    with pytest.raises(DataError, match="transform must have 16 values"):
        ThreeRScan(sample)
    write_sample(sample.parent / "c")
    c = sample.parent / "c"
    p = c / REF / "semseg.v2.json"
    d = json.loads(p.read_text())
    d["segGroups"][1]["obb"]["centroid"] = [0.0, float("nan"), 0.0]
    p.write_text(json.dumps(d))
    with pytest.raises(DataError, match=r"semseg\.v2\.json: segGroups\[1\] \(objectId 2\) has NaN"):
        ThreeRScan(c).scan(REF).objects()
    del d["segGroups"][1]["obb"]
    p.write_text(json.dumps(d))
    with pytest.raises(DataError, match=r"segGroups\[1\] is malformed \(KeyError: 'obb'\)"):
        ThreeRScan(c).scan(REF).objects()
    with pytest.raises(KeyError, match="'unknown-scan' is not a rescan"):
        ThreeRScan(c).scan("unknown-scan")
    shutil.rmtree(c / RESCAN)
    with pytest.raises(FileNotFoundError, match="3RScan scan folder not found"):
        ThreeRScan(c).pair(RESCAN)


def test_depth_shift_from_info(sample):
    info = sample / REF / "sequence" / "_info.txt"
    base = ThreeRScan(sample).scan(REF).frame(0).depth
    info.write_text(info.read_text().replace("m_depthShift = 1000", "m_depthShift = 2000"))
    np.testing.assert_allclose(ThreeRScan(sample).scan(REF).frame(0).depth, base / 2, rtol=1e-6)
    forced = ThreeRScan(sample, ThreeRScanConfig(depth_scale=1000.0)).scan(REF).frame(0).depth
    np.testing.assert_array_equal(forced, base)
