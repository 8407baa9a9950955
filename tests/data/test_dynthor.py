"""Dyn-THOR generation and reading on a tiny configuration generated once per module.

The tiny config: the ``small`` preset (160x120) with 12 keyframes per stage and 1-2 relocated
objects, seeds 0 (kitchen FloorPlan1) and 3 (bathroom FloorPlan401).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dsg_env.data.dynthor import (
    OLD_SUFFIX,
    DynThorDataset,
    DynThorSequence,
    dataset_stats,
    format_stats,
    generate_dataset,
    preset_config,
    scene_for_seed,
    sequence_name,
    split_seeds,
)
from dsg_env.data.gt_relations import RelationObject, gt_relations
from dsg_env.data.io import DataError
from dsg_env.eval.nodes import gt_objects_from_graph
from dsg_env.geometry import AABB, check_rigid
from dsg_env.graph import vocab
from dsg_env.sim.builtin.renderer import CompiledScene, RenderConfig, Renderer
from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

SEEDS = [0, 3]


def tiny_config(**over):
    base = {"min_relocated": 1, "max_relocated": 2, "trajectory": {"keyframes": 12}, "fsync": False, "threads": 1}
    base.update(over)
    return preset_config("small", **base)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dynthor") / "tiny"
    res = generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False)
    assert [r["name"] for r in res["generated"]] == [sequence_name(s) for s in SEEDS]
    return out


@pytest.fixture(scope="module")
def dataset(tiny) -> DynThorDataset:
    return DynThorDataset(tiny)


def _sim_for(seq: DynThorSequence) -> BuiltinSimulator:
    _, _, layout = scene_for_seed(seq.seed)
    return BuiltinSimulator(BuiltinConfig(width=seq.width, height=seq.height, nthreads=1), scene=seq.scene,
                            seed=layout)


def _apply_stage2(sim: BuiltinSimulator, seq: DynThorSequence) -> None:
    poses = [{"objectId": r["objectId"], "position": r["newPosition"], "yaw_deg": r["newYaw"]} for r in seq.relocations]
    res = sim.step("SetObjectPoses", objectPoses=poses)
    assert res.success, res.error_message


# -- layout, manifest, reader ------------------------------------------------------------------
def test_layout_and_manifest(tiny, dataset):
    m = json.loads((tiny / "manifest.json").read_text())
    assert m["format"] == "dsg-env/dynthor" and m["package_version"]
    assert m["seeds"] == SEEDS and m["config"]["trajectory"]["keyframes"] == 12
    assert len(dataset) == 2 and [s.kind for s in dataset] == ["kitchen", "bathroom"]
    for seq in dataset:
        for stage in ("stage1", "stage2"):
            for k in ("rgb", "depth", "instance"):
                assert len(list((seq.root / stage / k).glob("*.png"))) == 12
        assert (seq.root / "done.json").is_file()
        ann = seq.annotations
        assert ann["vocab"] == vocab.as_dict() and "relation_rules" in ann


def test_reader_round_trip_matches_the_simulator(dataset):
    """Stored frames are what the simulator renders at the stored pose (stage 1 and stage 2)."""
    seq = dataset[0]
    sim = _sim_for(seq)
    r = Renderer(RenderConfig(width=seq.width, height=seq.height, fov=seq.camera["fov"], shadows=False))
    np.testing.assert_allclose(seq.K, r.K)
    for stage in (0, 1):
        if stage == 1:
            _apply_stage2(sim, seq)
        cs = CompiledScene(sim.scene)
        for i in (0, 5, 11):
            f = seq.frame(stage, i)
            assert f.rgb.shape == (seq.height, seq.width, 3) and f.depth.dtype == np.float32
            check_rigid(f.T_wc)
            rgb, depth, inst = r.render(cs, f.meta["T_wc_gt"])
            assert np.abs(f.depth - depth).max() <= 0.5 / seq.depth_scale + 1e-6
            agree = (f.instance == inst).mean()
            assert agree > 0.995, f"stage {stage} frame {i}: instance agreement {agree}"
            assert np.abs(f.rgb.astype(int) - rgb.astype(int)).mean() < 1.0
            assert set(np.unique(f.instance)) <= set(f.instance_ids) | {0}


def test_relocated_objects_seen_in_both_stages(dataset):
    for seq in dataset:
        thr = seq.annotations["visibility"]["min_pixels"]
        need = seq.annotations["visibility"]["min_views"]
        assert seq.relocations, seq.name
        inst = {s: np.stack([seq.frame(s, i).instance for i in range(len(seq))]) for s in (0, 1)}
        for r in seq.relocations:
            iid = next(o.instance_id for o in seq.objects(0) if o.id == r["objectId"])
            n1 = int(((inst[0] == iid).sum(axis=(1, 2)) >= thr).sum())
            n2 = int(((inst[1] == iid).sum(axis=(1, 2)) >= thr).sum())
            assert n1 >= need and n2 >= need, (seq.name, r["objectId"], n1, n2)
            v = r["visibility"]
            assert (v["stage1_at_old"], v["stage2_at_new"]) == (n1, n2)
            assert v["stage2_old_place"] >= need and v["stage1_new_place"] >= need


def test_states_missing_has_appeared_twin(dataset):
    for seq in dataset:
        s1 = {o.id: o for o in seq.objects(0)}
        s2 = {o.id: o for o in seq.objects(1)}
        assert all(o.state == "stable" for o in s1.values())
        moved = {r["objectId"] for r in seq.relocations}
        missing = [o for o in s2.values() if o.state == "missing"]
        appeared = [o for o in s2.values() if o.state == "appeared"]
        assert len(missing) == len(appeared) == len(moved)
        for m in missing:
            assert m.id.endswith(OLD_SUFFIX) and m.twin in s2 and s2[m.twin].state == "appeared"
            assert s2[m.twin].twin == m.id
            np.testing.assert_allclose(m.box.min, s1[m.twin].box.min)
            np.testing.assert_allclose(m.box.max, s1[m.twin].box.max)
            assert np.linalg.norm(s2[m.twin].box.center - m.box.center) > 0.05
        for oid, o in s2.items():
            if o.state == "stable":
                assert oid not in moved
                np.testing.assert_allclose(o.box.min, s1[oid].box.min)
        assert set(s2) == set(s1) | {m.id for m in missing}


def test_gt_graph_for_the_evaluation(dataset):
    seq = dataset[1]
    g = seq.gt_graph()
    gts = gt_objects_from_graph(g)
    states = sorted({o.state for o in gts})
    assert states == ["appeared", "missing", "stable"]
    assert len(gts) == len(seq.objects(-1))
    assert g.stages == ["stage1", "stage2"]
    assert sorted(g.edges()) == sorted(seq.relations(-1))
    g1 = seq.gt_graph("stage1")
    assert all(n.state == "stable" for n in g1.nodes()) and sorted(g1.edges()) == sorted(seq.relations(0))
    obs = seq.gt_graph(observed_only=True)
    assert set(obs.node_ids()) <= set(g.node_ids())


def test_boxes_contain_object_points(dataset):
    for seq in dataset:
        sim = _sim_for(seq)
        for stage in (0, 1):
            if stage == 1:
                _apply_stage2(sim, seq)
            for o in seq.objects(stage):
                if o.state == "missing":
                    continue
                pts = sim.object_points(o.id, 200, seed=7)
                assert o.box.contains(pts, tol=1e-5).all(), (seq.name, stage, o.id)


def test_relations_refer_to_existing_objects(dataset):
    total = {}
    for seq in dataset:
        for stage in (0, 1):
            ids = {o.id for o in seq.objects(stage)}
            for s, p, o in seq.relations(stage):
                assert s in ids and o in ids and s != o
                assert p in vocab.PREDICATES
                assert not s.endswith(OLD_SUFFIX) and not o.endswith(OLD_SUFFIX)
                total[p] = total.get(p, 0) + 1
            # support edges agree with the objects' parents
            objs = {o.id: o for o in seq.objects(stage)}
            for s, p, o in seq.relations(stage):
                if p in ("on", "in"):
                    assert objs[s].parent == o and objs[s].inside == (p == "in")
    assert total.get("on", 0) > 0 and total.get("next to", 0) > 0


def test_identical_trajectories_across_stages(dataset):
    for seq in dataset:
        np.testing.assert_array_equal(seq.poses(0, gt=True), seq.poses(1, gt=True))
        np.testing.assert_array_equal(seq.poses(0), seq.poses(1))
        acts = seq.camera["actions"]
        assert len(acts) == len(seq) and all(a["action"] == "TeleportFull" for a in acts)
        kinds = [k["kind"] for k in seq.camera["trajectory"]["keyframes"]]
        assert "view" in kinds
        # look-down views exist and the camera moves around
        hor = [k["horizon_deg"] for k in seq.camera["trajectory"]["keyframes"]]
        assert max(hor) > 20.0
        pos = seq.poses(0)[:, :3, 3]
        assert np.ptp(pos[:, 0]) + np.ptp(pos[:, 1]) > 0.5


# -- determinism and resume --------------------------------------------------------------------
def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes(tiny, tmp_path):
    out = tmp_path / "again"
    generate_dataset(out, tiny_config(), seeds=[3], progress=False)
    a = _tree(tiny / sequence_name(3))
    b = _tree(out / sequence_name(3))
    assert a.keys() == b.keys()
    diff = [k for k in a if a[k] != b[k]]
    assert not diff, diff[:5]


def test_resume_skips_finished_sequences(tiny, tmp_path):
    out = tmp_path / "resume"
    shutil.copytree(tiny, out)
    a, b = (out / sequence_name(s) for s in SEEDS)
    before = {p: p.stat().st_mtime_ns for p in a.rglob("*") if p.is_file()}
    (b / "done.json").unlink()  # interrupted while writing b
    (b / "stage2" / "rgb" / "000007.png").unlink()
    with pytest.raises(DataError, match="incomplete"):
        DynThorDataset(out)
    res = generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False)
    assert res["skipped"] == [a.name] and [r["name"] for r in res["generated"]] == [b.name]
    assert {p: p.stat().st_mtime_ns for p in a.rglob("*") if p.is_file()} == before
    assert _tree(b) == _tree(tiny / b.name)
    with pytest.raises(DataError, match="another config"):
        generate_dataset(out, tiny_config(min_views=1), seeds=SEEDS, progress=False)


# -- bad input ---------------------------------------------------------------------------------
@pytest.fixture
def seq_copy(tiny, tmp_path) -> Path:
    dst = tmp_path / "seq"
    shutil.copytree(tiny / sequence_name(0), dst)
    return dst


def test_missing_frame(seq_copy):
    p = seq_copy / "stage1" / "depth" / "000004.png"
    p.unlink()
    seq = DynThorSequence(seq_copy)
    with pytest.raises(DataError, match="000004.png"):
        seq.frame("stage1", 4)
    seq.frame("stage1", 3)


def test_wrong_size_depth(seq_copy):
    p = seq_copy / "stage2" / "depth" / "000002.png"
    cv2.imwrite(str(p), np.zeros((10, 12), np.uint16))
    with pytest.raises(DataError, match=r"000002\.png.*12x10"):
        DynThorSequence(seq_copy).frame(1, 2)


def _edit_camera(root: Path, fn) -> None:
    p = root / "camera.json"
    d = json.loads(p.read_text())
    fn(d)
    p.write_text(json.dumps(d))


def test_non_rigid_pose(seq_copy):
    def bad(d):
        d["poses"]["stage2"][3][0][0] = 2.0

    _edit_camera(seq_copy, bad)
    with pytest.raises(DataError, match=r"camera\.json: poses\.stage2\[3\].*not a rigid"):
        DynThorSequence(seq_copy)


def test_nan_pose(seq_copy):
    p = seq_copy / "camera.json"
    d = json.loads(p.read_text())
    d["poses_gt"]["stage1"][0][1][3] = float("nan")
    p.write_text(json.dumps(d))  # Python writes NaN, which json.loads accepts
    with pytest.raises(DataError, match=r"poses_gt\.stage1\[0\].*NaN"):
        DynThorSequence(seq_copy)


def test_corrupt_json(seq_copy):
    p = seq_copy / "annotations.json"
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(DataError, match="annotations.json.*corrupt JSON"):
        DynThorSequence(seq_copy)


def test_relation_to_unknown_object(seq_copy):
    p = seq_copy / "annotations.json"
    d = json.loads(p.read_text())
    d["relations"]["stage1"].append(["Nope|1", "on", d["objects"]["stage1"][0]["id"], "support"])
    p.write_text(json.dumps(d))
    with pytest.raises(DataError, match="Nope"):
        DynThorSequence(seq_copy)


def test_incomplete_sequence(seq_copy):
    (seq_copy / "done.json").unlink()
    with pytest.raises(DataError, match="incomplete"):
        DynThorSequence(seq_copy)
    assert DynThorSequence(seq_copy, require_complete=False).num_keyframes() == 12


# -- realistic stage 2, CLI, stats, splits -----------------------------------------------------
def test_realistic_stage2_nuisances(tiny, tmp_path):
    out = tmp_path / "real"
    generate_dataset(out, tiny_config(realistic=True), seeds=[0], progress=False)
    real = DynThorSequence(out / sequence_name(0))
    clean = DynThorSequence(tiny / sequence_name(0))
    # stage 1 is untouched: same relocation, trajectory and bytes as the clean variant
    for k in ("rgb", "depth", "instance"):
        assert (real.root / "stage1" / k / "000003.png").read_bytes() == \
            (clean.root / "stage1" / k / "000003.png").read_bytes()
    np.testing.assert_array_equal(real.poses(1, gt=True), clean.poses(1, gt=True))
    dT = np.linalg.inv(real.poses(1, gt=True)) @ real.poses(1)
    trans = np.linalg.norm(dT[:, :3, 3], axis=1)
    assert 0 < trans.mean() < 0.05
    fr, fc = real.frame(1, 3), clean.frame(1, 3)
    assert np.array_equal(fr.instance, fc.instance)
    assert np.abs(fr.rgb.astype(int) - fc.rgb.astype(int)).mean() > 2.0
    valid = (fr.depth > 0) & (fc.depth > 0)
    assert (fr.depth == 0).sum() > (fc.depth == 0).sum()
    assert 0 < np.abs(fr.depth[valid] - fc.depth[valid]).mean() < 0.05
    assert real.annotations["nuisance"]["stage2"]["exposure"] > 0


def test_cli_generate_and_stats(tmp_path, capsys):
    from dsg_env.cli import main

    out = tmp_path / "cli"
    assert main(["data", "dynthor", "--small", "--out", str(out), "--seeds", "3:4", "--keyframes", "8", "--quiet",
                 "--no-fsync"]) == 0
    assert DynThorSequence(out / sequence_name(3)).num_keyframes() == 8
    capsys.readouterr()
    assert main(["data", "stats", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "sequences: 1 complete" in txt and sequence_name(3) in txt


def test_stats(tiny):
    st = dataset_stats(tiny)
    assert st["sequences"] == 2 and st["keyframes"] == 48 and st["relocated"] == st["missing"] >= 2
    assert st["observed"] <= st["objects"] and st["bytes"] > 0
    assert "relations" in format_stats(st)


def test_splits_hold_out_scenes():
    test, train = split_seeds("test"), split_seeds("train")
    assert len(test) == 20 and len(train) == 100
    scenes_test = {scene_for_seed(s)[0] for s in test}
    scenes_train = {scene_for_seed(s)[0] for s in train}
    assert not scenes_test & scenes_train
    assert [scene_for_seed(s)[1] for s in test].count("bathroom") == 5
    assert split_seeds(seeds="3:6") == [3, 4, 5]
    with pytest.raises(ValueError):
        split_seeds(seeds="6:3")


# -- GT relation rules on hand-made boxes ------------------------------------------------------
def _box(lo, hi):
    return AABB(np.array(lo, float), np.array(hi, float))


def test_gt_relation_rules():
    objs = [
        RelationObject("Table", _box([0, 0, 0], [1.0, 1.0, 0.75])),
        RelationObject("Mug", _box([0.1, 0.1, 0.75], [0.2, 0.2, 0.85]), parent="Table"),
        RelationObject("Bowl", _box([0.25, 0.1, 0.75], [0.4, 0.25, 0.82]), parent="Table"),
        RelationObject("Box", _box([0.3, 0.3, 0.0], [0.6, 0.6, 0.3])),
        RelationObject("Lamp", _box([0.1, 0.1, 1.3], [0.25, 0.25, 1.5])),
        RelationObject("Shelf", _box([0.0, 2.0, 0.0], [1.0, 2.4, 1.0])),
        RelationObject("Book", _box([0.1, 2.1, 0.3], [0.3, 2.3, 0.5]), parent="Shelf", inside=True),
        RelationObject("Chair", _box([1.05, 0.2, 0.0], [1.5, 0.7, 0.9])),
    ]
    rel = {(r.subject, r.predicate, r.object) for r in gt_relations(objs)}
    assert ("Mug", "on", "Table") in rel and ("Book", "in", "Shelf") in rel
    assert ("Mug", "next to", "Bowl") in rel  # same surface, 5 cm apart, the smaller is the subject
    assert ("Box", "under", "Table") in rel
    assert ("Mug", "below", "Lamp") in rel  # gap 0.45 m, overlapping footprints; the smaller is the subject
    assert ("Lamp", "above", "Table") in rel
    assert ("Chair", "next to", "Table") in rel
    assert not any(t[0] == "Mug" and t[2] == "Table" and t[1] != "on" for t in rel)  # one relation per pair
    with pytest.raises(ValueError, match="duplicate"):
        gt_relations(objs + [objs[0]])


# -- the trajectory planner on its own ---------------------------------------------------------
def _planner(scene="FloorPlan401", K=15):
    from dsg_env.data.trajectory import TrajectoryConfig, TrajectoryPlanner

    sim = BuiltinSimulator(BuiltinConfig(width=160, height=120, nthreads=1), scene=scene)
    cs = CompiledScene(sim.scene)
    pl = TrajectoryPlanner(sim.reachable_positions(), sim.config.grid_size, sim.config.camera_height, sim.renderer.K,
                           160, 120, [cs.raycaster], start=sim.agent_xy,
                           config=TrajectoryConfig(keyframes=K, frames_per_visit=2))
    return sim, pl


def test_planner_covers_receptacles_with_exact_keyframes():
    from dsg_env.data.trajectory import ViewTarget

    sim, pl = _planner()
    targets = [ViewTarget("receptacle:" + r, "receptacle", sim.object_points(r, 48), (0,), 1)
               for r in sim.room_info().receptacles]
    tr = pl.plan(targets)
    assert len(tr.keyframes) == 15 and not tr.unmet
    assert all(tr.predicted[t.name] >= 1 for t in targets)
    assert {k.kind for k in tr.keyframes} >= {"view"}
    for k in tr.keyframes:
        check_rigid(k.T_wc(sim.config.camera_height))
        assert sim.is_free(np.asarray(k.position[:2]))
    # the same inputs give the same plan
    assert pl.plan(targets).keyframes == tr.keyframes


def test_planner_reports_a_place_it_cannot_see():
    from dsg_env.data.trajectory import ViewTarget

    sim, pl = _planner()
    # points in the middle of a solid piece of furniture: every ray hits its surface first
    big = max((o for o in sim.objects() if o.receptacle and not o.structural), key=lambda o: o.aabb.volume)
    c = big.aabb.center
    hidden = c + np.random.default_rng(0).uniform(-0.02, 0.02, (48, 3))
    seen = ViewTarget("new:visible", "place", sim.object_points(big.object_id, 48), (0,), 2)
    tr = pl.plan([ViewTarget("old:hidden", "place", hidden, (0,), 2), seen])
    assert tr.unmet == ["old:hidden"] and tr.predicted["new:visible"] >= 2
    with pytest.raises(ValueError, match="kind"):
        pl.plan([ViewTarget("x", "room", hidden, (0,), 1)])


def test_gt_graph_through_the_node_evaluation(dataset):
    """A map that is the final GT scores P = R = 1, MRR = 0; one that keeps every old instance too
    (a static-scene method) leaves every missing object residual (MRR = 1)."""
    from dsg_env.eval.nodes import PredObject, evaluate_nodes, exact_label_similarity

    seq = dataset[0]
    gts = gt_objects_from_graph(seq.gt_graph())
    final = [PredObject(g.id, g.label, box=g.box) for g in gts if g.state != "missing"]
    m = evaluate_nodes(final, gts, label_sim=exact_label_similarity)
    assert m.tp == m.n_gt == len(final) and m.n_residual == 0 and m.n_missing == len(seq.relocations)
    stale = final + [PredObject(g.id, g.label, box=g.box) for g in gts if g.state == "missing"]
    m2 = evaluate_nodes(stale, gts, label_sim=exact_label_similarity)
    assert m2.tp == m2.n_gt and m2.n_residual == m2.n_missing


def test_trajectory_covers_the_receptacles(dataset):
    for seq in dataset:
        recs = [o for o in seq.objects(0) if o.attrs.get("receptacle") and o.type not in ("Floor",)]
        seen = [o for o in recs if o.n_views > 0]
        assert len(seen) >= 0.9 * len(recs), (seq.name, [o.id for o in recs if o.n_views == 0])
        objs = seq.objects(0)
        assert sum(o.n_views > 0 for o in objs) >= 0.85 * len(objs)


def test_interrupted_generation_resumes_to_the_same_bytes(tiny, tmp_path, monkeypatch):
    import dsg_env.data.dynthor.generate as dyn

    out = tmp_path / "interrupted"
    real = dyn.write_bytes_atomic
    calls = {"n": 0}
    per_seq = 12 * 2 * 3  # keyframes x stages x (rgb, depth, instance)

    def flaky(path, data, fsync=True):
        calls["n"] += 1
        if calls["n"] > per_seq + 30:  # the first sequence is done, the second stops in its stage 1
            raise KeyboardInterrupt("simulated interruption")
        return real(path, data, fsync=fsync)

    monkeypatch.setattr(dyn, "write_bytes_atomic", flaky)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False)
    monkeypatch.setattr(dyn, "write_bytes_atomic", real)
    second = out / sequence_name(SEEDS[1])
    assert (out / sequence_name(SEEDS[0]) / "done.json").is_file() and not (second / "done.json").exists()
    with pytest.raises(DataError, match="incomplete"):
        DynThorSequence(second)
    res = generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False)
    assert res["skipped"] == [sequence_name(SEEDS[0])]
    assert _tree(out) == _tree(tiny)


def test_corrupt_finished_sequence_is_not_complete(tiny, tmp_path, capsys):
    """A truncated PNG of a finished sequence: damaged for the reader, stats and the resume, which regenerates it."""
    from dsg_env.cli import main
    from dsg_env.data.dynthor import check_sequence, is_complete

    out = tmp_path / "damaged"
    shutil.copytree(tiny, out)
    a, b = (out / sequence_name(s) for s in SEEDS)
    assert is_complete(a, tiny_config()) and check_sequence(a, verify=True) == ("complete", "")
    png = a / "stage1" / "depth" / "000005.png"
    png.write_bytes(png.read_bytes()[:100])  # truncated
    state, detail = check_sequence(a)
    assert state == "damaged" and "000005.png has 100 bytes" in detail
    assert not is_complete(a, tiny_config())
    with pytest.raises(DataError, match="damaged.*000005.png"):
        DynThorDataset(out)
    assert DynThorDataset(out, allow_incomplete=True).names == [b.name]
    assert main(["data", "stats", str(out)]) == 0
    txt = capsys.readouterr().out
    assert "1 complete, 0 incomplete, 1 damaged" in txt and f"damaged: {a.name}: " in txt and "000005.png" in txt
    st = dataset_stats(out)
    assert st["sequences"] == 1 and list(st["damaged"]) == [a.name]
    res = generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False)
    assert res["skipped"] == [b.name] and [r["name"] for r in res["generated"]] == [a.name]
    assert list(res["damaged"]) == [a.name] and _tree(a) == _tree(tiny / a.name)
    # the same size but other bytes: only --verify (the recorded sha256) sees it
    data = bytearray(png.read_bytes())
    data[-20] ^= 0xFF
    png.write_bytes(bytes(data))
    assert check_sequence(a) == ("complete", "")
    assert check_sequence(a, verify=True)[0] == "damaged" and is_complete(a, tiny_config())
    assert main(["data", "stats", str(out), "--verify"]) == 0
    assert "1 damaged" in capsys.readouterr().out
    res = generate_dataset(out, tiny_config(), seeds=SEEDS, progress=False, verify=True)
    assert [r["name"] for r in res["generated"]] == [a.name] and "sha256" in res["damaged"][a.name]
    assert _tree(out) == _tree(tiny)


def test_done_json_records_sizes_and_digests(tiny):
    import hashlib

    root = tiny / sequence_name(0)
    d = json.loads((root / "done.json").read_text())
    files = {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file() and p.name != "done.json"}
    assert d["files"] == len(files) == len(d["sizes"]) and d["bytes"] == sum(map(len, files.values()))
    assert d["sizes"] == {k: len(v) for k, v in files.items()}
    assert d["sha256"] == {k: hashlib.sha256(v).hexdigest() for k, v in files.items()}
    assert len(d["digest"]) == 64 and DynThorSequence(root).digest == d["digest"]


def test_cli_resume_regenerates_a_damaged_sequence(tmp_path, capsys):
    from dsg_env.cli import main

    out = tmp_path / "cli"
    argv = ["data", "dynthor", "--small", "--out", str(out), "--seeds", "3:4", "--keyframes", "6", "--quiet",
            "--no-fsync"]
    assert main(argv) == 0
    seq = out / sequence_name(3)
    before = _tree(seq)
    (seq / "stage2" / "rgb" / "000001.png").write_bytes(b"")
    capsys.readouterr()
    assert main(argv) == 0
    txt = capsys.readouterr().out
    assert f"{seq.name}: damaged (" in txt and "1 generated, 0 already complete" in txt
    assert _tree(seq) == before
    assert main(argv + ["--verify"]) == 0 and "0 generated, 1 already complete" in capsys.readouterr().out


def test_cli_size_option(tmp_path):
    from dsg_env.cli import main

    out = tmp_path / "sized"
    assert main(["data", "dynthor", "--small", "--size", "96x72", "--out", str(out), "--seeds", "3:4",
                 "--keyframes", "6", "--quiet", "--no-fsync"]) == 0
    seq = DynThorSequence(out / sequence_name(3))
    assert (seq.width, seq.height) == (96, 72) and seq.frame(0, 0).rgb.shape == (72, 96, 3)
    assert main(["data", "dynthor", "--small", "--size", "big", "--out", str(tmp_path / "x"), "--quiet"]) == 2
