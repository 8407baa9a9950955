import numpy as np
import pytest

from dsg_env.geometry import box_iou_matrix
from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.rooms import format_object_id, generate


@pytest.mark.parametrize("kind", cat.ROOM_KINDS)
def test_rooms_are_furnished_and_deterministic(kind):
    a, b = generate(kind, 7), generate(kind, 7)
    assert [o.object_id for o in a.objects] == [o.object_id for o in b.objects]
    for oa, ob in zip(a.objects, b.objects):
        np.testing.assert_array_equal(oa.world_vertices(), ob.world_vertices())
    c = generate(kind, 8)
    assert [o.object_id for o in c.objects] != [o.object_id for o in a.objects]
    small = [o for o in a.objects if o.category == "small"]
    assert 15 <= len(small) <= 40
    types = {o.object_type for o in a.objects}
    assert {"Floor", "Wall", "Ceiling"} <= types
    assert sum(o.object_type == "Wall" for o in a.objects) == 4
    assert len({o.object_id for o in a.objects}) == len(a.objects)
    assert len({o.instance_id for o in a.objects}) == len(a.objects)
    furniture = [o for o in a.objects if o.category == "furniture"]
    assert len(furniture) >= 5


def test_kind_specific_furniture():
    want = {"kitchen": {"CounterTop", "Fridge", "Sink"}, "living_room": {"Sofa"}, "bedroom": {"Bed"},
            "bathroom": {"Toilet", "Bathtub", "Sink"}}
    for kind, types in want.items():
        for seed in range(3):
            got = {o.object_type for o in generate(kind, seed).objects}
            assert types <= got, (kind, seed, types - got)


@pytest.mark.parametrize("kind", cat.ROOM_KINDS)
def test_small_objects_rest_on_allowed_surfaces_without_overlap(kind):
    sc = generate(kind, 3)
    by_id = sc.by_id
    small = [o for o in sc.objects if o.category == "small"]
    n_inside = 0
    for o in small:
        par = by_id[o.parent]
        assert cat.can_place(o.object_type, par.object_type)
        bottom = o.aabb().min[2]
        zs = [z for (_lo, _hi, z, _c, _i) in par.world_surfaces()]
        assert min(abs(bottom - z) for z in zs) < 1e-6, (o.object_id, bottom, zs)  # resting, not floating
        n_inside += o.parent_inside
    mins = np.array([o.aabb().min for o in small])
    maxs = np.array([o.aabb().max for o in small])
    iou = box_iou_matrix(mins, maxs, mins, maxs)
    np.fill_diagonal(iou, 0)
    assert iou.max() == 0.0


def test_some_objects_inside_open_shelves_or_cabinets():
    total = sum(o.parent_inside for kind in cat.ROOM_KINDS for s in range(3)
                for o in generate(kind, s).objects if o.category == "small")
    assert total >= 6


def test_object_id_format_matches_ai2thor():
    assert format_object_id("Bread", (-0.78, 1.0, 0.21)) == "Bread|-00.78|+01.00|+00.21"
    sc = generate("kitchen", 1)
    import re

    pat = re.compile(r"^[A-Za-z]+\|[+-]\d\d\.\d\d\|[+-]\d\d\.\d\d\|[+-]\d\d\.\d\d$")
    assert all(pat.match(o.object_id) for o in sc.objects)


def test_bad_kind_and_seed():
    with pytest.raises(ValueError, match="unknown room kind"):
        generate("garage", 1)
    with pytest.raises(ValueError, match="non-negative"):
        generate("kitchen", -1)
