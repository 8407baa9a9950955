"""Node supports and the merge of duplicate fragments (mapping.merge)."""

from __future__ import annotations

import numpy as np

from dsg_env.geometry import aabb_from_points, voxel_downsample
from dsg_env.mapping import MapConfig, SemanticGaussianMap
from dsg_env.mapping.config import MergeConfig
from dsg_env.mapping.merge import merge_pairs, overlap_ratio
from dsg_env.mapping.objects import MapObject
from dsg_env.mapping.support import Support
from tests.mapping.conftest import detections, feature, poses


def _obj(oid, pts, label="Box", stage=0, n_obs=1):
    o = MapObject(oid, feature(label), n_obs=n_obs, stage_created=stage)
    o.label_votes[label] += 1.0
    o.support = Support(0.01, 0.03)
    o.support.add(np.asarray(pts, dtype=np.float64))
    return o


def test_voxel_downsample_keeps_a_fixed_grid():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 0.1, size=(500, 3))
    once = voxel_downsample(p, 0.02)
    assert len(once) <= 125 and np.all(np.floor(once / 0.02) <= 4)
    # downsampling a grown cloud again leaves every voxel where it was (open3d's grid moves with the minimum)
    more = np.concatenate([once, rng.uniform(0.2, 0.3, size=(200, 3))])
    again = voxel_downsample(more, 0.02)
    keys_once = {tuple(k) for k in np.floor(once / 0.02).astype(int)}
    keys_again = {tuple(k) for k in np.floor(again / 0.02).astype(int)}
    assert keys_once <= keys_again
    np.testing.assert_allclose(voxel_downsample(p, 0.0), p)


def test_overlap_ratio_is_over_the_smaller_support():
    a = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
    b = np.array([[0.01, 0.0, 0.0], [0.29, 0.0, 0.0]])
    assert overlap_ratio(a, b, 0.02) == 1.0 and overlap_ratio(b, a, 0.02) == 1.0
    assert overlap_ratio(a, b + [0.0, 0.015, 0.0], 0.02) == 1.0 and overlap_ratio(a, b + [0.0, 0.03, 0.0], 0.02) == 0.0
    assert overlap_ratio(a, np.zeros((0, 3)), 0.02) == 0.0


def test_merge_pairs_joins_overlapping_fragments_of_one_label_into_the_older():
    rng = np.random.default_rng(1)
    box = rng.uniform([0, 0, 0], [0.3, 0.3, 0.3], size=(800, 3))
    objs = {
        1: _obj(1, box[:500], stage=0, n_obs=5),
        2: _obj(2, box[300:], stage=1),  # a stage-2 fragment of object 1
        3: _obj(3, box[:400] + [0.0, 0.0, 0.0], label="Bin"),  # same place, other semantics: never merged
        4: _obj(4, box + [2.0, 0.0, 0.0]),  # same label, elsewhere
    }
    assert merge_pairs(objs, MergeConfig()) == [(1, 2)]
    assert merge_pairs(objs, MergeConfig(overlap=1.01)) == []


def test_objects_detected_in_one_keyframe_are_never_merged():
    rng = np.random.default_rng(1)
    box = rng.uniform([0, 0, 0], [0.3, 0.3, 0.3], size=(800, 3))
    objs = {1: _obj(1, box[:500], n_obs=5), 2: _obj(2, box[300:]), 5: _obj(5, box[100:600])}
    objs[1].seen_in = {(0, 3), (0, 4)}
    objs[2].seen_in = {(0, 4)}  # two detections of keyframe 4: two objects, however they overlap
    objs[5].seen_in = {(1, 4)}  # keyframe 4 of the next stage: another frame
    veto = MergeConfig(distinct_codetected=True)
    assert merge_pairs(objs, veto) == [(1, 5)]
    assert merge_pairs(objs, MergeConfig())[0] in {(1, 2), (1, 5)}  # the default merges by overlap alone
    objs[5].seen_in = {(1, 7)}
    objs[2].seen_in = {(1, 7)}  # 2 and 5 are apart; once one joins 1, the other may not join in the same pass
    assert len(merge_pairs(objs, veto)) == 1


def test_map_merges_a_duplicate_and_relabels_its_gaussians(box_scene):
    m = SemanticGaussianMap(MapConfig(width=96, height=72, merge=MergeConfig(enabled=False)))
    frames = [box_scene.render(T, i) for i, T in enumerate(poses(3))]
    for f in frames:
        m.update(f, detections(f))
    box = next(o for o, ob in m.objects_by_id.items() if ob.label == "Box")
    # force a duplicate: the next view's Box detection creates a second object
    f = box_scene.render(poses(4)[3], 3)
    dets = detections(f)
    dup = m._new_object(next(d for d in dets if d.label == "Box"), f.index)
    m._grow_support(m.objects_by_id[dup], f, next(d for d in dets if d.label == "Box").mask)
    m.store.append(np.zeros((3, 3)) + 1.9, np.full(3, 0.01), np.full((3, 3), 0.5), dup)
    n_box = int((m.store.obj_ids == box).sum())
    pairs = merge_pairs(m.objects_by_id, m.config.merge)
    assert pairs == [(box, dup)]
    m.merge_objects(*pairs[0])
    assert dup not in m.objects_by_id and int((m.store.obj_ids == dup).sum()) == 0
    assert int((m.store.obj_ids == box).sum()) == n_box + 3
    assert m.merged[-1]["dropped"] == dup and m.objects_by_id[box].n_obs == 4
    assert all(not (kf.labels == dup).any() for kf in m.keyframes)


def test_node_points_are_the_support_of_associated_detections(box_scene):
    m = SemanticGaussianMap(MapConfig(width=96, height=72))
    for i, T in enumerate(poses(3)):
        f = box_scene.render(T, i)
        m.update(f, detections(f))
    info = {o.label: o for o in m.objects()}
    lo, size = np.array(box_scene.boxes[1][0]), np.array(box_scene.boxes[1][1])
    b = aabb_from_points(info["Box"].points)
    # the support lies on the box's visible faces: inside its true extent, up to a voxel
    assert np.all(b.min >= lo - 0.02) and np.all(b.max <= lo + size + 0.02)
    gauss = SemanticGaussianMap(MapConfig(width=96, height=72, node_points="gaussians"))
    for i, T in enumerate(poses(3)):
        f = box_scene.render(T, i)
        gauss.update(f, detections(f))
    g = {o.label: o for o in gauss.objects()}
    assert len(g["Box"].points) == int(((gauss.store.obj_ids == 1) & (gauss.store.opacities >= 0.1)).sum())


def test_support_votes_drop_a_bleed_seen_in_one_view():
    rng = np.random.default_rng(2)
    cup = rng.uniform([0, 0, 0.8], [0.1, 0.1, 0.9], size=(300, 3))
    s = Support(0.01, 0.03)
    for k in range(3):  # three views of the cup; the first mask bled onto the table beside it
        pts = cup[rng.permutation(len(cup))[:200]]
        if k == 0:
            pts = np.concatenate([pts, rng.uniform([0.2, 0, 0.78], [0.4, 0.1, 0.8], size=(80, 3))])
        s.add(pts)
    one, two = s.node_points(1), s.node_points(2)
    assert one[:, 0].max() > 0.3 and two[:, 0].max() < 0.13  # the table bleed is gone with two votes
    assert len(two) >= 0.8 * len(voxel_downsample(cup, 0.01))
    t = Support(0.01, 0.03)
    t.add(cup[:5])
    assert len(t.node_points(2)) == len(t)  # too few points left: the votes are not trusted
    s.absorb(t)
    assert s.votes().max() >= 3
