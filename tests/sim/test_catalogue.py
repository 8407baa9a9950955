import numpy as np
import pytest

from dsg_env.sim.builtin import catalogue as cat
from dsg_env.sim.builtin.meshes import BUILDERS, build

ISSUE_RECEPTACLES = ["CounterTop", "DiningTable", "Fridge", "Cabinet", "Shelf", "Sofa", "Bed", "Desk", "Dresser",
                     "SideTable", "Sink", "Toilet", "Bathtub", "TVStand", "CoffeeTable"]
ISSUE_PICKUPABLE = ["Apple", "Mug", "Cup", "Bowl", "Plate", "Pot", "Pan", "Bread", "Knife", "Book", "Laptop",
                    "CellPhone", "RemoteControl", "KeyChain", "Pillow", "Vase", "Statue", "Box", "AlarmClock", "CD",
                    "TeddyBear", "SoapBar", "SoapBottle", "ToiletPaper", "SprayBottle", "Candle", "Towel"]


def test_issue_types_present_with_flags():
    for t in ISSUE_RECEPTACLES:
        assert cat.spec(t).receptacle, t
    for t in ISSUE_PICKUPABLE:
        s = cat.spec(t)
        assert s.pickupable and not s.moveable, t  # AI2-THOR: pickupable objects are not 'moveable'
    assert len(cat.RECEPTACLE_TYPES) >= 12 and len(cat.PICKUPABLE_TYPES) >= 25
    assert cat.spec("Chair").moveable and not cat.spec("Chair").pickupable


def test_sizes_colours_and_placement_rules_are_plausible():
    for t, s in cat.CATALOGUE.items():
        lo, hi = np.array(s.size_min), np.array(s.size_max)
        assert np.all(lo > 0) and np.all(hi >= lo) and np.all(hi < 3.0), t
        assert s.colors and all(0 <= c <= 1 for col in s.colors for c in col), t
    for t, s in cat.SMALL.items():
        assert s.receptacles and all(r in cat.CATALOGUE for r in s.receptacles), t
        assert set(s.rooms) <= set(cat.ROOM_KINDS) and s.rooms, t
        assert np.max(s.size_max) < 0.6, t  # small objects are small
    assert cat.can_place("Apple", "CounterTop") and not cat.can_place("Pillow", "Sink")
    with pytest.raises(KeyError, match="unknown object type"):
        cat.spec("Spaceship")


@pytest.mark.parametrize("t", sorted(cat.CATALOGUE))
def test_every_type_has_a_mesh_within_its_size(t):
    s = cat.spec(t)
    size = (np.array(s.size_min) + np.array(s.size_max)) / 2
    m, surf = build(t, size, s.colors[0])
    lo, hi = m.bounds()
    assert m.n_triangles >= 12 and len(m.colors) == m.n_triangles == len(m.textures)
    assert lo[2] >= -1e-9 and hi[2] <= size[2] * 1.4 + 0.3  # stands on z = 0
    assert np.all(np.abs(lo[:2]) <= size[:2] * 0.75 + 0.05)
    if s.receptacle and t not in ("Chair", "Cabinet") and t in cat.FURNITURE:
        assert surf, f"{t} is a receptacle without support surfaces"


def test_silhouettes_mug_handle_and_chair_legs():
    m, _ = build("Mug", (0.12, 0.1, 0.1), (1, 1, 1))
    lo, hi = m.bounds()
    assert hi[0] - 0.12 * 0.36 > 0.02  # the handle sticks out of the cylinder on +x
    c, _ = build("Chair", (0.45, 0.45, 0.9), (0.5, 0.3, 0.2))
    low = c.vertices[c.vertices[:, 2] < 0.2]
    # four separate legs: low vertices cluster in the four corners, none in the middle
    assert np.all(np.abs(low[:, 0]) > 0.1) and np.all(np.abs(low[:, 1]) > 0.1)
    assert c.vertices[:, 2].max() > 0.85  # it has a back


def test_bad_sizes_raise():
    with pytest.raises(ValueError, match="positive"):
        build("Mug", (0.1, -0.1, 0.1), (1, 1, 1))
    assert set(cat.CATALOGUE) <= set(BUILDERS)
