import numpy as np
import pytest

from dsg_env.geometry import box_iou_matrix
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.rooms import generate
from dsg_env.sim.relocation import (
    RelocationConfig,
    add_object,
    movable_objects,
    relocate_object,
    relocate_random,
    remove_object,
)


def _no_overlap(scene):
    small = [o for o in scene.objects if o.enabled and o.category == "small"]
    mins = np.array([o.aabb().min for o in small])
    maxs = np.array([o.aabb().max for o in small])
    iou = box_iou_matrix(mins, maxs, mins, maxs)
    np.fill_diagonal(iou, 0)
    return iou.max() == 0.0


def _resting(scene, o):
    par = scene.get(o.parent)
    zs = [z for (_lo, _hi, z, _c, _i) in par.world_surfaces()]
    return min(abs(o.aabb().min[2] - z) for z in zs) < 1e-6


@pytest.mark.parametrize("kind", cat.ROOM_KINDS)
def test_random_relocation_moves_objects_to_other_allowed_receptacles(kind):
    sc = generate(kind, 5)
    before = {o.object_id: (o.parent, o.aabb()) for o in sc.objects}
    moves = relocate_random(sc, np.random.default_rng(0), n=8)
    assert 1 <= len(moves) <= 8
    assert len({m.object_id for m in moves}) == len(moves)
    for m in moves:
        o = sc.get(m.object_id)
        assert m.from_receptacle == before[m.object_id][0] != m.to_receptacle == o.parent
        assert cat.can_place(o.object_type, sc.get(o.parent).object_type)
        assert _resting(sc, o)
        assert not np.allclose(o.aabb().center, before[m.object_id][1].center)
        np.testing.assert_allclose(m.new_position, o.center())
    assert _no_overlap(sc)
    # untouched objects did not move
    moved = {m.object_id for m in moves}
    for o in sc.objects:
        if o.object_id not in moved:
            np.testing.assert_array_equal(o.aabb().min, before[o.object_id][1].min)


def test_relocation_is_seeded_and_bounded():
    def run(seed):
        sc = generate("living_room", 2)
        return [(m.object_id, m.to_receptacle, tuple(np.round(m.new_position, 6)))
                for m in relocate_random(sc, np.random.default_rng(seed))]

    assert run(3) == run(3)
    assert run(3) != run(4)
    for seed in range(5):
        assert 1 <= len(run(seed)) <= RelocationConfig().max_objects
    sc = generate("kitchen", 1)
    with pytest.raises(ValueError, match=">= 0"):
        relocate_random(sc, np.random.default_rng(0), n=-1)
    assert relocate_random(sc, np.random.default_rng(0), n=0) == []


def test_explicit_relocation_inside_a_shelf_and_errors():
    sc = generate("kitchen", 1)
    shelf = next((o for o in sc.objects if o.object_type == "Shelf"), None)
    assert shelf is not None
    mug = next(o for o in movable_objects(sc) if cat.can_place(o.object_type, "Shelf") and o.parent != shelf.object_id)
    r = None
    for s in range(10):
        r = relocate_object(sc, mug.object_id, np.random.default_rng(s), receptacle_id=shelf.object_id)
        if r is not None:
            break
    assert r is not None and r.to_receptacle == shelf.object_id and mug.parent == shelf.object_id
    assert _resting(sc, mug) and _no_overlap(sc)
    fridge = next(o for o in sc.objects if o.object_type == "Fridge")
    with pytest.raises(ValueError, match="cannot be placed"):
        relocate_object(sc, mug.object_id, np.random.default_rng(0), receptacle_id=fridge.object_id)
    with pytest.raises(ValueError, match="not a movable"):
        relocate_object(sc, fridge.object_id, np.random.default_rng(0))
    with pytest.raises(KeyError, match="invalid"):
        relocate_object(sc, "Mug|+09.00|+09.00|+09.00", np.random.default_rng(0))


def test_remove_and_add_objects():
    sc = generate("bedroom", 1)
    o = movable_objects(sc)[0]
    n = len(movable_objects(sc))
    remove_object(sc, o.object_id)
    assert len(movable_objects(sc)) == n - 1 and not o.enabled
    holder = sc.get(movable_objects(sc)[0].parent)
    with pytest.raises(ValueError, match="rest on or in it"):
        remove_object(sc, holder.object_id)
    new = add_object(sc, "Book", np.random.default_rng(1))
    assert new is not None and new.object_id.startswith("Book|") and new.object_id != o.object_id
    assert new.instance_id > max(x.instance_id for x in sc.objects if x is not new)
    assert _resting(sc, new) and _no_overlap(sc)
    with pytest.raises(ValueError, match="only small object types"):
        add_object(sc, "Fridge", np.random.default_rng(0))
    floor = next(x for x in sc.objects if x.object_type == "Floor")
    with pytest.raises(ValueError, match="structural"):
        remove_object(sc, floor.object_id)


def test_simulator_ground_truth_updates_after_relocation(fresh_sim):
    sim = fresh_sim("FloorPlan201")
    before = {o.object_id: o for o in sim.objects()}
    moves = sim.relocate(n=5, seed=2)
    after = {o.object_id: o for o in sim.objects()}
    assert set(before) == set(after)
    for m in moves:
        a, b = before[m.object_id], after[m.object_id]
        assert a.parent_receptacles == [m.from_receptacle] and b.parent_receptacles == [m.to_receptacle]
        assert not np.allclose(a.aabb.center, b.aabb.center)
        assert m.object_id in after[m.to_receptacle].receptacle_object_ids
        assert m.object_id not in after[m.from_receptacle].receptacle_object_ids
        pts = sim.object_points(m.object_id, 64)
        assert np.all(b.aabb.contains(pts, tol=1e-6))
    # the renderer sees the new layout: instance pixels land inside the new boxes
    from dsg_env.geometry import backproject

    for m in moves:
        o = after[m.object_id]
        sim.step("Teleport", position=sim.reachable_positions()[
            np.argmin(np.linalg.norm(sim.reachable_positions()[:, :2] - o.position[:2], axis=1))], yaw_deg=0.0)
        for yaw in range(0, 360, 45):
            sim.step("Teleport", yaw_deg=float(yaw), horizon=30.0)
            f = sim.frame()
            sel = f.instance == o.instance_id
            if sel.any():
                pts = backproject(f.depth, f.K, f.T_wc, mask=sel)
                assert np.all(o.aabb.contains(pts, tol=5e-3))
