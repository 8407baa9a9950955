import numpy as np
import pytest

from dsg_env.geometry import AABB, Frame
from dsg_env.relations.describe import (
    COLOUR_TABLE,
    DescribeConfig,
    RuleDescriber,
    colour_names,
    context_box,
    mask_box,
    size_class,
)
from dsg_env.relations.objects import (
    RelationObject,
    View,
    build_relation_objects,
    label_from_object_id,
    select_best_views,
)
from dsg_env.relations.synthetic import box_surface_points

MUG, BOWL, PLANT, TABLE, BOOK = (f"{t}|{k}" for k, t in enumerate(["Mug", "Bowl", "HousePlant", "DiningTable",
                                                                     "Book"]))
ID_MAP = {1: MUG, 2: BOWL, 3: PLANT, 4: TABLE, 5: BOOK}


def scene_image():
    """100x100: a red-and-white mug in the middle, a blue bowl left, a green plant right, a brown table
    below, a yellow book in the far corner (outside the 2.5x context crop)."""
    rgb = np.full((100, 100, 3), 200, np.uint8)
    inst = np.zeros((100, 100), np.int32)

    def paint(iid, rows, cols, colour):
        rgb[rows[0]:rows[1], cols[0]:cols[1]] = colour
        inst[rows[0]:rows[1], cols[0]:cols[1]] = iid

    paint(4, (62, 90), (10, 90), (120, 75, 40))
    paint(1, (40, 60), (40, 54), (220, 30, 30))
    paint(1, (40, 60), (54, 60), (250, 250, 250))
    paint(2, (42, 58), (20, 35), (30, 60, 210))
    paint(3, (42, 58), (65, 80), (40, 170, 50))
    paint(5, (0, 8), (0, 10), (240, 215, 50))
    return rgb, inst


def test_crop_boxes():
    m = np.zeros((100, 100), bool)
    m[40:60, 40:60] = True
    assert mask_box(m) == (40, 60, 40, 60)
    assert context_box((40, 60, 40, 60), 2.5, (100, 100)) == (25, 75, 25, 75)
    assert context_box((0, 10, 90, 100), 2.5, (100, 100)) == (0, 18, 82, 100)  # clipped at the borders
    with pytest.raises(ValueError, match="empty"):
        mask_box(np.zeros((4, 4), bool))


def test_colour_table_prototypes_name_themselves():
    for name, rgb in COLOUR_TABLE.items():
        assert colour_names(np.array([rgb] * 10, np.uint8))[0][0] == name
    names = colour_names(np.array([(220, 30, 30)] * 70 + [(250, 250, 250)] * 30, np.uint8))
    assert [n for n, _ in names] == ["red", "white"]
    assert names[0][1] == pytest.approx(0.7)


def test_rule_describer_reads_colours_and_neighbours():
    rgb, inst = scene_image()
    views = select_best_views([(rgb, inst, ID_MAP)])
    mug = RelationObject.from_points(MUG, "Mug", box_surface_points((0, 0, 0.8), (0.08, 0.08, 0.1), 100, 0),
                                     views[MUG])
    d = RuleDescriber().describe(mug)
    assert d.describer == "rule"
    assert d.colours == ["red", "white"]
    assert d.size_class == "small"
    got = {(n.label, n.direction) for n in d.neighbours}
    assert got == {("Bowl", "left"), ("HousePlant", "right"), ("DiningTable", "below")}
    assert all(n.object_id != BOOK for n in d.neighbours)  # outside the context crop
    assert d.category == "Mug"
    assert "red and white" in d.object_text and "Mug" in d.object_text
    for phrase in ("a Bowl to the left of it", "a HousePlant to the right of it", "a DiningTable below it"):
        assert phrase in d.visual_context
    assert d.structured() == {"category": "Mug", "visual_context": d.visual_context}
    # A smaller context (1.0 = the mask box itself) sees no neighbour.
    assert RuleDescriber(DescribeConfig(context_scale=1.0)).describe(mug).neighbours == []


def test_rule_describer_without_labels_or_view():
    rgb, inst = scene_image()
    view = View(rgb, inst == 1)  # no labels image: the surroundings' colours are described
    obj = RelationObject.from_points(MUG, "Mug", np.zeros((1, 3)) + [0, 0, 1], view)
    d = RuleDescriber().describe(obj)
    assert d.neighbours == [] and "surroundings" in d.context_text
    table = RelationObject.from_points(TABLE, "DiningTable", box_surface_points((0, 0, 0.4), (1.5, 0.8, 0.75), 50))
    d2 = RuleDescriber().describe(table)
    assert d2.size_class == "large" and d2.frame_index == -1 and "no image" in d2.context_text


def test_size_classes():
    cfg = DescribeConfig()
    assert size_class(np.array([0.1, 0.1, 0.2]), cfg) == "small"
    assert size_class(np.array([0.5, 0.4, 0.2]), cfg) == "medium"
    assert size_class(np.array([1.5, 0.4, 0.2]), cfg) == "large"


def test_best_view_is_the_largest_area():
    rgb, inst = scene_image()
    small = np.zeros_like(inst)
    small[10:15, 10:15] = 1  # the mug seen small in frame 0
    small[50:95, 0:95] = 4
    frames = [Frame(rgb, np.ones((100, 100), np.float32), np.eye(3), np.eye(4), index=7, instance=small,
                    instance_ids=ID_MAP),
              (rgb, inst, ID_MAP)]
    views = select_best_views(frames, labels={MUG: "Mug"})
    assert views[MUG].frame_index == 1 and views[MUG].area == 400
    assert views[TABLE].frame_index == 7  # larger in the first frame
    assert views[MUG].labels_by_id[3] == (PLANT, "HousePlant")  # named from the id when no label given
    assert views[MUG].instance_id == 1


def test_build_relation_objects():
    rgb, inst = scene_image()
    pts = box_surface_points((0, 0, 0.8), (0.08, 0.08, 0.1), 50, 0)
    gt_box = AABB([-1, -1, 0], [1, 1, 1])
    objs = build_relation_objects([(MUG, "Mug", pts), ("Fork|9", "Fork", pts)], [(rgb, inst, ID_MAP)],
                                  boxes={"Fork|9": gt_box})
    assert objs[0].view is not None and objs[0].view.area == 400
    assert objs[1].view is None and objs[1].box is gt_box
    np.testing.assert_allclose(objs[0].box.min, pts.min(0))
    with pytest.raises(ValueError, match="duplicate"):
        build_relation_objects([(MUG, "Mug", pts), (MUG, "Mug", pts)])
    assert label_from_object_id("Mug|+0.10|+0.90|+1.20") == "Mug"


def test_view_validation():
    rgb = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="empty"):
        View(rgb, np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="does not match"):
        View(rgb, np.ones((5, 10), bool))
    with pytest.raises(ValueError, match="uint8"):
        View(rgb.astype(np.float32), np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="labels_image"):
        View(rgb, np.ones((10, 10), bool), labels_image=np.zeros((3, 3), np.int32))
    with pytest.raises(ValueError, match="observation 0"):
        select_best_views(["not an observation"])
