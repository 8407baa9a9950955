"""The noisy-oracle graph source: rates, seeding, nested scales, change tracking, calibration, env."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from dsg_env.envs.noise_model import _jitter_iou_table
from dsg_env.envs.noisy_graph import NoiseModel, NoisyOracleSource
from dsg_env.geometry import AABB, Frame, intrinsics_from_fov, yaw_pitch_pose
from dsg_env.sim.base import SimObject

TYPES = ("Apple", "Bowl", "Cup", "Mug", "Plate", "Spoon")


class FakeSim:
    """``objects()`` of a grid of boxes; ``move`` relocates some (the simulator calls the source makes:
    ``objects()`` and the protocol's ``scene_version``)."""

    def __init__(self, n: int):
        self.scene_version = 0
        self.objs = []
        for i in range(n):
            c = np.array([(i % 20) * 1.0, (i // 20) * 1.0, 0.5])
            self.objs.append(SimObject(f"{TYPES[i % len(TYPES)]}|{i}", TYPES[i % len(TYPES)], i + 1, c, 0.0,
                                       AABB.from_center_size(c, [0.2, 0.3, 0.4])))

    def objects(self):
        return list(self.objs)

    def move(self, ids, dxy=(0.0, 40.0)):
        self.scene_version += 1
        for o in self.objs:
            if o.object_id in ids:
                o.aabb = AABB(o.aabb.min + [*dxy, 0], o.aabb.max + [*dxy, 0])


def _graph(noise, n=600, seed=0, moved=(), see_all=False):
    sim = FakeSim(n)
    src = NoisyOracleSource(noise)
    src.rng = np.random.default_rng(seed)
    src.start(sim, [])
    sim.move(moved)
    src.begin_episode(sim, moved)
    return src.graph(), sim, src


def _iou(a: AABB, b: AABB) -> float:
    lo, hi = np.maximum(a.min, b.min), np.minimum(a.max, b.max)
    inter = float(np.prod(np.clip(hi - lo, 0, None)))
    return inter / (float(np.prod(a.size)) + float(np.prod(b.size)) - inter)


def _within(x: float, p: float, n: int) -> bool:
    """``x`` (a fraction of ``n`` Bernoulli(p) trials) within 4 standard deviations of ``p``."""
    return abs(x - p) <= 4.0 * np.sqrt(p * (1 - p) / n) + 1e-9


def test_rates_are_respected():
    nm = NoiseModel(miss_rate=0.2, label_rate=0.15, box_error_rate=0.1, box_jitter=0.05, duplicate_rate=0.3,
                    spurious_rate=0.05, ghost_rate=0.4, track_changes=False)
    n = 600
    moved = [f"{TYPES[i % len(TYPES)]}|{i}" for i in range(0, n, 3)]  # 200 moved
    g, sim, _ = _graph(nm, n=n, moved=moved)
    truth = {o.object_id: o for o in sim.objects()}
    kept = [i for i in truth if i in g]
    assert _within(1 - len(kept) / n, nm.miss_rate, n)
    relabelled = [i for i in kept if g.node(i).label != truth[i].object_type]
    assert _within(len(relabelled) / len(kept), nm.label_rate, len(kept))
    bad_box = [i for i in kept if _iou(g.node(i).box, truth[i].aabb) < 0.3]
    assert _within(len(bad_box) / len(kept), nm.box_error_rate, len(kept))
    good = [_iou(g.node(i).box, truth[i].aabb) for i in kept if i not in bad_box]
    assert 0.6 < np.mean(good) < 0.99  # jittered, not exact
    dups = [x for x in g.node_ids() if "#dup" in x and "#old" not in x]  # fragments of the current instances
    assert abs(len(dups) / len(kept) - nm.duplicate_rate) < 4 * np.sqrt(nm.duplicate_rate / len(kept))
    for d in dups:  # a fragment lies inside its object, with its label
        base = d.split("#dup")[0]
        assert g.node(d).label == g.node(base).label and _iou(g.node(d).box, truth[base].aabb) < 0.3
    ghosts = [x for x in g.node_ids() if x.endswith("#old")]
    # a ghost is an old instance that survives (ghost_rate) and was not missed by the walkthrough (miss_rate)
    assert _within(len(ghosts) / len(moved), nm.ghost_rate * (1 - nm.miss_rate), len(moved))
    assert all(g.node(i).state == "appeared" for i in moved if i in g)
    spur = [x for x in g.node_ids() if x.startswith("spurious#")]
    assert abs(len(spur) - nm.spurious_rate * n) < 4 * np.sqrt(nm.spurious_rate * n)


def test_zero_noise_is_the_oracle_and_scales_nest():
    g0, sim, _ = _graph(NoiseModel().scaled(0), n=100)
    assert sorted(g0.node_ids()) == sorted(o.object_id for o in sim.objects())
    assert all(np.allclose(g0.node(o.object_id).box.min, o.aabb.min) for o in sim.objects())
    base = NoiseModel(miss_rate=0.3, label_rate=0.2, box_error_rate=0.0)
    missed = [set(o.object_id for o in sim.objects()) - set(_graph(base.scaled(k), n=100, seed=5)[0].node_ids())
              for k in (0.5, 1.0, 2.0)]
    assert missed[0] <= missed[1] <= missed[2] and len(missed[0]) < len(missed[2])
    assert base.scaled(2.0).miss_rate == pytest.approx(0.6) and base.scaled(4.0).miss_rate == 1.0


def test_equal_seeds_give_equal_graphs():
    nm = NoiseModel(miss_rate=0.2, label_rate=0.1, box_error_rate=0.1, box_jitter=0.1, duplicate_rate=0.2,
                    spurious_rate=0.02)
    a, b, c = (_graph(nm, n=80, seed=s)[0].to_json() for s in (7, 7, 8))
    assert a == b and a != c


def test_moves_are_known_once_seen():
    nm = NoiseModel().scaled(0)  # no noise; track_changes by default
    moved = ["Apple|0"]
    g, sim, src = _graph(nm, n=20, moved=moved)
    assert "Apple|0" not in g and "Apple|0#old" in g  # the walkthrough's instance, at the old place
    new = next(o for o in sim.objects() if o.object_id == "Apple|0")
    K = intrinsics_from_fov(64, 64, 90.0)
    blank = np.zeros((64, 64), np.float32)
    inst = np.zeros((64, 64), np.int32)
    inst[:6, :6] = new.instance_id  # 36 pixels of it
    away = yaw_pitch_pose([50.0, 50.0, 1.0], 0.0)
    src.observe(sim, Frame(np.zeros((64, 64, 3), np.uint8), blank, K, away, instance=inst))
    g = src.graph()
    assert g.node("Apple|0").state == "appeared" and "Apple|0#old" in g
    old = src._moved["Apple|0"]
    look = yaw_pitch_pose(old.center - [1.0, 0.0, 0.0], 0.0)  # 1 m in front of the old place, facing it
    src.observe(sim, Frame(np.zeros((64, 64, 3), np.uint8), blank, K, look, instance=np.zeros((64, 64), np.int32)))
    assert "Apple|0#old" not in src.graph() and "Apple|0" in src.graph()
    occluded = np.full((64, 64), 0.5, np.float32)  # a wall 0.5 m in front of the camera hides the old place
    _, sim2, src2 = _graph(nm, n=20, moved=moved)
    src2.observe(sim2, Frame(np.zeros((64, 64, 3), np.uint8), occluded, K, look))
    assert "Apple|0#old" in src2.graph()


def _results(tmp_path, **over):
    nodes = {"tp": 60, "n_pred": 80, "n_gt": 100, "n_missing": 10, "n_residual": 3,
             "matches": [{"pred_id": str(i), "gt_id": str(i), "iou": 0.8, "label_sim": 1.0} for i in range(60)],
             "attribution": {"lost": {"culled_stable": 2, "label": 4, "box_large": 6, "box_small": 3, "box_offset": 1,
                                      "taken": 3, "never_created": 15},
                             "fp": {"duplicate": 8, "ghost": 3, "mislocated": 12, "mislabelled": 4, "spurious": 5}}}
    nodes.update(over)
    recs = [{"sequence": "s0", "method": "dsg", "nodes": nodes},
            {"sequence": "s0", "method": "conceptgraphs", "nodes": {**nodes, "n_residual": 9}}]
    p = tmp_path / "results.json"
    p.write_text(json.dumps({"config": {"width": 80}, "records": recs}))
    return p


def test_from_results(tmp_path):
    p = _results(tmp_path)
    m = NoiseModel.from_results(p)
    assert m.miss_rate == pytest.approx(20 / 100)
    assert m.label_rate == pytest.approx(4 / 80) and m.box_error_rate == pytest.approx(10 / 80)
    assert m.box_error_mix == (6.0, 3.0, 1.0)
    assert m.duplicate_rate == pytest.approx(8 / 80) and m.ghost_rate == pytest.approx(0.3)
    assert m.spurious_rate == pytest.approx((5 + 2) / 100)  # 2 mislocated FPs beyond the 10 box losses
    sig, iou = _jitter_iou_table()
    assert m.box_jitter > 0 and abs(float(np.interp(m.box_jitter, sig, iou)) - 0.8) < 0.02  # the run's mean TP IoU
    assert m.calibration["method"] == "dsg" and m.calibration["config"] == {"width": 80}
    assert NoiseModel.from_results(p, method="conceptgraphs").ghost_rate == pytest.approx(0.9)
    assert NoiseModel.from_dict(json.loads(json.dumps(m.to_dict()))) == m
    assert NoiseModel.coerce({"results": str(p), "scale": 0.5}).miss_rate == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no records of method 'dynamicgsg'"):
        NoiseModel.from_results(p, method="dynamicgsg")
    with pytest.raises(FileNotFoundError, match="is not a file"):
        NoiseModel.from_results(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="not a JSON file"):
        NoiseModel.from_results(tmp_path / "bad.json")


@pytest.mark.parametrize("bad", [{"miss_rate": 1.5}, {"duplicate_rate": -1.0}, {"box_error_mix": (0, 0, 0)},
                                 {"seen_pixels": 0}, {"miss": 0.1}])
def test_bad_noise_models_are_refused(bad):
    with pytest.raises(ValueError):
        NoiseModel.from_dict(bad)


def test_env_with_the_noisy_oracle(tmp_path):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import tasks  # noqa: F401

    p = _results(tmp_path)
    env = gym.make("DSG/MovedObjectSearch-Kitchen-v0", graph_source="noisy-oracle", graph_noise=str(p),
                   width=64, height=64, max_steps=20)
    check_env(env.unwrapped, skip_render_check=True)
    _, info = env.reset(seed=4)
    assert info["graph_source"] == "noisy-oracle" and env.unwrapped.source.noise.miss_rate == pytest.approx(0.2)
    ref = gym.make("DSG/MovedObjectSearch-Kitchen-v0", graph_source="oracle", width=64, height=64, max_steps=20)
    o_ref, i_ref = ref.reset(seed=4)
    o, i = env.reset(seed=4)  # the noise draws leave the scene, relocation and goal of the seed alone
    assert i["moved_ids"] == i_ref["moved_ids"] and o["goal"] == o_ref["goal"] and i["scene"] == i_ref["scene"]
    assert env.unwrapped.graph_accuracy()["f1"] < 1.0 == ref.unwrapped.graph_accuracy()["f1"]
    with pytest.raises(FileNotFoundError):
        gym.make("DSG/ObjectSearch-Kitchen-v0", graph_source="noisy-oracle", graph_noise=str(tmp_path / "x.json"))


def test_from_episodes_and_save_load(tmp_path):
    from dsg_env.eval.nodes import GTObject
    from dsg_env.graph.scene_graph import SceneGraph

    sim = FakeSim(10)
    gts = [GTObject(o.object_id, o.object_type, o.aabb) for o in sim.objects()]
    old = AABB.from_center_size([30.0, 30.0, 0.5], [0.2, 0.3, 0.4])
    gts.append(GTObject("Apple|0#old", "Apple", old, "missing"))
    g = SceneGraph()
    for o in sim.objects()[2:]:  # two objects missed
        g.add_node(o.object_id, o.object_type, box=o.aabb)
    g.add_node("ghost", "Apple", box=old)  # the old instance of the moved apple, still there
    ep = {"graph": g, "gt": gts}
    m = NoiseModel.from_episodes([ep, ep])
    assert m.miss_rate == pytest.approx(0.2) and m.ghost_rate == 1.0 and m.spurious_rate == 0.0
    assert m.calibration["episodes"] == 2 and m.calibration["counts"]["n_gt"] == 20
    # the ghost rate counts only the old places the agent looked at
    assert NoiseModel.from_episodes([{**ep, "looked": set()}]).ghost_rate == 0.0
    assert NoiseModel.from_episodes([{**ep, "looked": {"Apple|0#old"}}]).ghost_rate == 1.0
    p = m.save(tmp_path / "noise.json")
    assert NoiseModel.load(p) == m == NoiseModel.coerce(str(p))
    (tmp_path / "bad.json").write_text(json.dumps({"miss_rate": 3.0}))
    with pytest.raises(ValueError, match="bad.json"):
        NoiseModel.load(tmp_path / "bad.json")


def test_a_second_move_must_be_seen_again():
    nm = NoiseModel().scaled(0)
    g, sim, src = _graph(nm, n=20, moved=["Apple|0"])
    new = next(o for o in sim.objects() if o.object_id == "Apple|0")
    K = intrinsics_from_fov(64, 64, 90.0)
    inst = np.zeros((64, 64), np.int32)
    inst[:6, :6] = new.instance_id
    frame = Frame(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), np.float32), K,
                  yaw_pitch_pose([50.0, 50.0, 1.0], 0.0), instance=inst)
    src.observe(sim, frame)
    assert "Apple|0" in src.graph()
    sim.move(["Apple|0"], dxy=(5.0, 0.0))  # a relocation event during the episode
    src.set_moved(sim, ["Apple|0"])
    assert "Apple|0" not in src.graph() and "Apple|0#old" in src.graph()
    src.observe(sim, frame)
    assert np.allclose(src.graph().node("Apple|0").box.min, new.aabb.min)


def test_an_object_the_agent_sees_is_missed_at_the_seen_rate():
    nm = NoiseModel(miss_rate=1.0, seen_miss_rate=0.0, box_error_rate=0.0, box_jitter=0.0, duplicate_rate=0.0,
                    ghost_rate=0.0, spurious_rate=0.0)
    g, sim, src = _graph(nm, n=20)
    assert len(g) == 0  # the walkthrough mapped nothing
    K = intrinsics_from_fov(64, 64, 90.0)
    inst = np.zeros((64, 64), np.int32)
    a, b = sim.objects()[3], sim.objects()[4]
    inst[:6, :6] = a.instance_id  # 36 pixels: seen
    inst[10:13, 10:13] = b.instance_id  # 9 pixels: below seen_pixels
    frame = Frame(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), np.float32), K,
                  yaw_pitch_pose([50.0, 50.0, 1.0], 0.0), instance=inst)
    src.observe(sim, frame)
    assert src.graph().node_ids() == [a.object_id] and np.allclose(src.graph().node(a.object_id).box.min, a.aabb.min)
    src.observe(sim, Frame(frame.rgb, frame.depth, K, frame.T_wc, instance=np.zeros((64, 64), np.int32)))
    assert src.graph().node_ids() == [a.object_id]  # once seen, it stays
    # without seen_miss_rate, seeing changes nothing; a new episode forgets what was seen
    g2, sim2, src2 = _graph(replace(nm, seen_miss_rate=None), n=20)
    src2.observe(sim2, frame)
    assert len(src2.graph()) == 0
    src.begin_episode(sim, [])
    assert len(src.graph()) == 0
    assert nm.scaled(0.5).seen_miss_rate == 0.0 and NoiseModel(seen_miss_rate=0.2).scaled(2).seen_miss_rate == 0.4
    with pytest.raises(ValueError, match="seen_miss_rate"):
        NoiseModel(seen_miss_rate=1.5)


def test_from_episodes_counts_the_misses_of_seen_objects_apart():
    from dsg_env.eval.nodes import GTObject
    from dsg_env.graph.scene_graph import SceneGraph

    sim = FakeSim(10)
    gts = [GTObject(o.object_id, o.object_type, o.aabb) for o in sim.objects()]
    g = SceneGraph()
    for o in sim.objects()[3:]:  # objects 0, 1, 2 missed
        g.add_node(o.object_id, o.object_type, box=o.aabb)
    ids = [o.object_id for o in sim.objects()]
    m = NoiseModel.from_episodes([{"graph": g, "gt": gts, "seen": set(ids[2:6])}])  # 1 of 4 seen missed, 2 of 6 not
    assert m.miss_rate == pytest.approx(2 / 6) and m.seen_miss_rate == pytest.approx(1 / 4)
    assert m.calibration["seen"] == [2, 6, 1, 4]
    assert NoiseModel.from_episodes([{"graph": g, "gt": gts}]).seen_miss_rate is None
    skipped = NoiseModel.from_episodes([{"graph": g, "gt": gts, "seen": set(ids[2:6]), "skip": {ids[0]}}])
    assert skipped.calibration["seen"] == [1, 5, 1, 4]


def test_what_the_walkthrough_showed_is_mapped_at_the_seen_rate():
    nm = NoiseModel(miss_rate=1.0, seen_miss_rate=0.0, box_error_rate=0.0, box_jitter=0.0, duplicate_rate=0.0,
                    ghost_rate=0.0, spurious_rate=0.0)
    sim = FakeSim(20)
    a, b = sim.objects()[0], sim.objects()[5]
    K = intrinsics_from_fov(64, 64, 90.0)
    inst = np.zeros((64, 64), np.int32)
    inst[:6, :6] = a.instance_id
    inst[20:26, 20:26] = b.instance_id
    walk = [Frame(np.zeros((64, 64, 3), np.uint8), np.zeros((64, 64), np.float32), K,
                  yaw_pitch_pose([50.0, 50.0, 1.0], 0.0), instance=inst)]
    src = NoisyOracleSource(nm)
    src.start(sim, walk)
    assert src.walkthrough_shown == {a.object_id, b.object_id}
    sim.move([a.object_id])
    src.begin_episode(sim, [a.object_id])
    # b is mapped; a moved: its old node is the walkthrough's (shown), its new place is not known yet
    assert sorted(src.graph().node_ids()) == sorted([b.object_id, f"{a.object_id}#old"])
