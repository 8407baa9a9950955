"""Object catalogue of the built-in simulator: AI2-THOR object types with their flags and sizes.

Flags follow AI2-THOR's meaning: ``pickupable`` objects can be carried, ``moveable`` objects can be
pushed but not picked up (chairs), ``receptacle`` objects can hold others. Sizes are real-world
ranges in metres ``(x: width, y: depth, z: height)`` in the object's local frame (front = local +y).
``receptacles`` lists the receptacle types an object may rest on or in, like AI2-THOR's placement
restrictions; ``rooms`` the room kinds it appears in with a relative frequency.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dsg_env.sim.scenes import ROOM_KINDS

__all__ = ["can_place", "CATALOGUE", "FURNITURE", "ObjectSpec", "PICKUPABLE_TYPES", "RECEPTACLE_TYPES",
           "ROOM_KINDS", "SMALL", "spec", "STRUCTURAL_TYPES"]


@dataclass(frozen=True)
class ObjectSpec:
    """One AI2-THOR object type.

    Attributes:
        object_type: AI2-THOR type name (``"Mug"``).
        pickupable, moveable, receptacle: AI2-THOR flags.
        size_min, size_max: ``(x, y, z)`` metres, sampled uniformly (one shared factor for small objects).
        colors: candidate RGB base colours in [0, 1].
        receptacles: receptacle types the object may be placed on or in.
        rooms: ``{room_kind: weight}`` where the type appears as a small object.
        materials: AI2-THOR ``salientMaterials``.
        mass: kilograms (metadata only).
    """

    object_type: str
    pickupable: bool = False
    moveable: bool = False
    receptacle: bool = False
    size_min: tuple[float, float, float] = (0.1, 0.1, 0.1)
    size_max: tuple[float, float, float] = (0.1, 0.1, 0.1)
    colors: tuple[tuple[float, float, float], ...] = ((0.6, 0.6, 0.6),)
    receptacles: tuple[str, ...] = ()
    rooms: dict[str, float] = field(default_factory=dict)
    materials: tuple[str, ...] = ("Plastic",)
    mass: float = 0.5


def _c(*hexes: str) -> tuple[tuple[float, float, float], ...]:
    return tuple(tuple(int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4)) for h in hexes)


_WOODS = _c("a0764a", "8b5a2b", "c49a6c", "6e4a2f", "d8b98c")
_FABRIC = _c("4f6d8f", "7a8c5a", "9c4a3c", "6b6b73", "c2a878", "3d5a6b")
_TABLES = ("CounterTop", "DiningTable", "CoffeeTable", "SideTable", "Desk", "Dresser", "TVStand", "Shelf")
_KITCHEN = ("CounterTop", "DiningTable", "Shelf", "Cabinet")
_LIVING = ("CoffeeTable", "SideTable", "TVStand", "Shelf", "DiningTable", "Desk", "Dresser")
_SOFT = ("Sofa", "ArmChair", "Bed")
_BATH = ("CounterTop", "Shelf", "Toilet", "SideTable", "Cabinet")

FURNITURE: dict[str, ObjectSpec] = {s.object_type: s for s in [
    ObjectSpec("CounterTop", receptacle=True, size_min=(1.2, 0.6, 0.9), size_max=(2.6, 0.65, 0.92),
               colors=_c("d9d4cc", "3a3a3c", "b8b0a2", "e8e2d6"), materials=("Stone",), mass=100.0),
    ObjectSpec("Cabinet", receptacle=True, size_min=(0.6, 0.35, 0.7), size_max=(1.2, 0.38, 0.75),
               colors=_c("f0ede6", "8b5a2b", "c49a6c"), materials=("Wood",), mass=20.0),
    ObjectSpec("Fridge", receptacle=True, size_min=(0.7, 0.7, 1.75), size_max=(0.85, 0.75, 1.95),
               colors=_c("dcdcdc", "b0b4b8", "f2f2f2"), materials=("Metal",), mass=80.0),
    ObjectSpec("DiningTable", receptacle=True, size_min=(1.1, 0.75, 0.74), size_max=(1.6, 0.95, 0.78),
               colors=_WOODS, materials=("Wood",), mass=30.0),
    ObjectSpec("CoffeeTable", receptacle=True, size_min=(0.9, 0.5, 0.4), size_max=(1.2, 0.65, 0.46),
               colors=_WOODS, materials=("Wood",), mass=15.0),
    ObjectSpec("SideTable", receptacle=True, size_min=(0.45, 0.4, 0.55), size_max=(0.55, 0.45, 0.65),
               colors=_WOODS, materials=("Wood",), mass=8.0),
    ObjectSpec("Desk", receptacle=True, size_min=(1.1, 0.6, 0.74), size_max=(1.4, 0.7, 0.76),
               colors=_WOODS, materials=("Wood",), mass=25.0),
    ObjectSpec("Dresser", receptacle=True, size_min=(0.9, 0.45, 0.8), size_max=(1.3, 0.5, 0.95),
               colors=_WOODS, materials=("Wood",), mass=40.0),
    ObjectSpec("TVStand", receptacle=True, size_min=(1.2, 0.4, 0.45), size_max=(1.6, 0.45, 0.55),
               colors=_WOODS + _c("2b2b2b"), materials=("Wood",), mass=20.0),
    ObjectSpec("Shelf", receptacle=True, size_min=(0.8, 0.35, 1.2), size_max=(1.1, 0.4, 1.6),
               colors=_WOODS + _c("f0ede6"), materials=("Wood",), mass=25.0),
    ObjectSpec("Sofa", receptacle=True, size_min=(1.8, 0.85, 0.8), size_max=(2.3, 0.95, 0.9),
               colors=_FABRIC, materials=("Fabric",), mass=50.0),
    ObjectSpec("ArmChair", receptacle=True, moveable=True, size_min=(0.85, 0.8, 0.8), size_max=(0.95, 0.9, 0.9),
               colors=_FABRIC, materials=("Fabric",), mass=20.0),
    ObjectSpec("Chair", moveable=True, receptacle=True, size_min=(0.42, 0.42, 0.88), size_max=(0.48, 0.46, 0.95),
               colors=_WOODS, materials=("Wood",), mass=5.0),
    ObjectSpec("Bed", receptacle=True, size_min=(1.4, 2.0, 0.9), size_max=(1.8, 2.1, 1.1),
               colors=_c("6b8cae", "b5838d", "8fa88a", "d9c5a0", "7d7d9c"), materials=("Fabric",), mass=80.0),
    ObjectSpec("Sink", receptacle=True, size_min=(0.6, 0.55, 0.88), size_max=(0.8, 0.62, 0.92),
               colors=_c("c8ccd0", "f4f4f4"), materials=("Metal",), mass=10.0),
    ObjectSpec("Toilet", receptacle=True, size_min=(0.4, 0.65, 0.78), size_max=(0.42, 0.7, 0.8),
               colors=_c("f6f6f4", "eeeeea"), materials=("Ceramic",), mass=30.0),
    ObjectSpec("Bathtub", receptacle=True, size_min=(0.7, 1.5, 0.55), size_max=(0.8, 1.7, 0.6),
               colors=_c("f6f6f4", "e8ece8"), materials=("Ceramic",), mass=60.0),
    ObjectSpec("StoveBurner", receptacle=True, size_min=(0.22, 0.22, 0.03), size_max=(0.26, 0.26, 0.035),
               colors=_c("2a2a2a", "3a3a3a"), materials=("Metal",), mass=2.0),
    ObjectSpec("Television", size_min=(0.9, 0.22, 0.6), size_max=(1.2, 0.25, 0.78),
               colors=_c("101418", "0c1a2a"), materials=("Glass",), mass=12.0),
    ObjectSpec("FloorLamp", moveable=True, size_min=(0.35, 0.35, 1.5), size_max=(0.4, 0.4, 1.7),
               colors=_c("efe6cf", "d8cdb4"), materials=("Fabric",), mass=4.0),
    ObjectSpec("GarbageCan", moveable=True, size_min=(0.3, 0.3, 0.4), size_max=(0.35, 0.35, 0.5),
               colors=_c("5a5f66", "a0a4a8"), materials=("Metal",), mass=2.0),
]}

# Structural surfaces (ids of their own so perception can ignore them).
STRUCTURAL_TYPES = ("Floor", "Wall", "Ceiling")

SMALL: dict[str, ObjectSpec] = {s.object_type: s for s in [
    ObjectSpec("Apple", True, size_min=(0.07, 0.07, 0.07), size_max=(0.09, 0.09, 0.09),
               colors=_c("b3261e", "c8a02a", "6f9a2a"), receptacles=_KITCHEN + ("Bowl", "Plate"),
               rooms={"kitchen": 3}, materials=("Food",), mass=0.2),
    ObjectSpec("Tomato", True, size_min=(0.07, 0.07, 0.06), size_max=(0.09, 0.09, 0.075),
               colors=_c("d23a22", "e0502a"), receptacles=_KITCHEN, rooms={"kitchen": 2}, materials=("Food",)),
    ObjectSpec("Mug", True, receptacle=True, size_min=(0.11, 0.09, 0.09), size_max=(0.13, 0.1, 0.11),
               colors=_c("f2f2f2", "2d5d9f", "c23b22", "2f6b3a", "e0b000"),
               receptacles=_KITCHEN + ("CoffeeTable", "SideTable", "Desk", "TVStand"),
               rooms={"kitchen": 3, "living_room": 1, "bedroom": 1}, materials=("Ceramic",)),
    ObjectSpec("Cup", True, receptacle=True, size_min=(0.07, 0.07, 0.1), size_max=(0.09, 0.09, 0.13),
               colors=_c("e8f0f8", "5fa0c8", "f0c0a0"), receptacles=_KITCHEN + ("CoffeeTable", "SideTable"),
               rooms={"kitchen": 2, "living_room": 1}, materials=("Glass",)),
    ObjectSpec("Bowl", True, receptacle=True, size_min=(0.15, 0.15, 0.06), size_max=(0.2, 0.2, 0.08),
               colors=_c("f4f0e6", "b04a3a", "3a6ea5"), receptacles=_KITCHEN + ("DiningTable",),
               rooms={"kitchen": 2}, materials=("Ceramic",)),
    ObjectSpec("Plate", True, receptacle=True, size_min=(0.22, 0.22, 0.02), size_max=(0.27, 0.27, 0.025),
               colors=_c("f6f6f2", "e8e4d8", "9ec3d8"), receptacles=_KITCHEN, rooms={"kitchen": 2},
               materials=("Ceramic",)),
    ObjectSpec("Pot", True, receptacle=True, size_min=(0.3, 0.22, 0.15), size_max=(0.36, 0.26, 0.2),
               colors=_c("8a8d91", "3a3a3c", "b5651d"), receptacles=("CounterTop", "Shelf", "Sink", "StoveBurner"),
               rooms={"kitchen": 1.5}, materials=("Metal",), mass=1.5),
    ObjectSpec("Pan", True, receptacle=True, size_min=(0.42, 0.24, 0.05), size_max=(0.5, 0.28, 0.06),
               colors=_c("2b2b2d", "4a4a4e"), receptacles=("CounterTop", "Sink", "Shelf", "StoveBurner"),
               rooms={"kitchen": 1.5}, materials=("Metal",), mass=1.0),
    ObjectSpec("Kettle", True, size_min=(0.2, 0.17, 0.2), size_max=(0.23, 0.19, 0.24),
               colors=_c("c0c4c8", "b03028", "f0f0f0"), receptacles=("CounterTop", "Shelf", "DiningTable"),
               rooms={"kitchen": 1}, materials=("Metal",), mass=1.0),
    ObjectSpec("Bread", True, size_min=(0.25, 0.12, 0.1), size_max=(0.32, 0.15, 0.13),
               colors=_c("c68a3e", "a8702e"), receptacles=_KITCHEN, rooms={"kitchen": 2}, materials=("Food",)),
    ObjectSpec("Knife", True, size_min=(0.25, 0.03, 0.02), size_max=(0.32, 0.035, 0.025),
               colors=_c("d0d4d8"), receptacles=("CounterTop", "DiningTable", "Sink", "Cabinet"),
               rooms={"kitchen": 1.5}, materials=("Metal",), mass=0.1),
    ObjectSpec("Bottle", True, size_min=(0.07, 0.07, 0.25), size_max=(0.08, 0.08, 0.3),
               colors=_c("2a7a3a", "5a3a1a", "a0c8e0"), receptacles=_KITCHEN + ("SideTable",),
               rooms={"kitchen": 1.5, "living_room": 0.5}, materials=("Glass",)),
    ObjectSpec("Book", True, size_min=(0.15, 0.22, 0.025), size_max=(0.2, 0.28, 0.05),
               colors=_c("8c1c13", "1f4e79", "2e6930", "d4a017", "5b2c6f", "333333"),
               receptacles=_TABLES + _SOFT, rooms={"living_room": 3, "bedroom": 3, "kitchen": 0.3},
               materials=("Paper",)),
    ObjectSpec("Laptop", True, size_min=(0.32, 0.42, 0.22), size_max=(0.36, 0.46, 0.25),
               colors=_c("3a3b3e", "c0c2c6"), receptacles=("Desk", "CoffeeTable", "DiningTable", "Bed", "Sofa",
                                                            "SideTable", "Dresser"),
               rooms={"living_room": 1, "bedroom": 1.5}, materials=("Metal",), mass=1.5),
    ObjectSpec("CellPhone", True, size_min=(0.07, 0.14, 0.008), size_max=(0.08, 0.16, 0.01),
               colors=_c("111111", "d8d8dc", "2a3a5a"), receptacles=_TABLES + _SOFT,
               rooms={"living_room": 1.5, "bedroom": 1.5}, materials=("Metal",), mass=0.2),
    ObjectSpec("RemoteControl", True, size_min=(0.045, 0.18, 0.02), size_max=(0.055, 0.22, 0.025),
               colors=_c("1a1a1a", "3a3a3a"), receptacles=("CoffeeTable", "SideTable", "TVStand", "Sofa", "ArmChair",
                                                            "Dresser"),
               rooms={"living_room": 2, "bedroom": 0.5}, materials=("Plastic",), mass=0.1),
    ObjectSpec("KeyChain", True, size_min=(0.08, 0.04, 0.01), size_max=(0.1, 0.05, 0.012),
               colors=_c("c0c0c0"), receptacles=_TABLES, rooms={"living_room": 1, "bedroom": 1},
               materials=("Metal",), mass=0.05),
    ObjectSpec("Pillow", True, size_min=(0.4, 0.4, 0.12), size_max=(0.5, 0.5, 0.16),
               colors=_FABRIC + _c("e8e0d0"), receptacles=("Sofa", "ArmChair", "Bed"),
               rooms={"living_room": 2, "bedroom": 2}, materials=("Fabric",)),
    ObjectSpec("Vase", True, size_min=(0.12, 0.12, 0.22), size_max=(0.16, 0.16, 0.32),
               colors=_c("2f6f8f", "c84b31", "e8e0c8", "5a7d3a"), receptacles=_TABLES,
               rooms={"living_room": 2, "bedroom": 1, "kitchen": 0.5, "bathroom": 0.5}, materials=("Ceramic",)),
    ObjectSpec("Statue", True, size_min=(0.1, 0.1, 0.2), size_max=(0.13, 0.13, 0.3),
               colors=_c("b08d57", "7a7a7a", "e0e0d8"), receptacles=_TABLES,
               rooms={"living_room": 1.5, "bedroom": 0.5, "kitchen": 0.3}, materials=("Ceramic",)),
    ObjectSpec("Box", True, size_min=(0.25, 0.2, 0.15), size_max=(0.35, 0.3, 0.22),
               colors=_c("b08850", "c8a070", "8a6a40"), receptacles=_TABLES + ("Bed",),
               rooms={"living_room": 1, "bedroom": 1}, materials=("Paper",)),
    ObjectSpec("AlarmClock", True, size_min=(0.12, 0.07, 0.12), size_max=(0.14, 0.08, 0.14),
               colors=_c("c0392b", "2c3e50", "ecf0f1"), receptacles=("SideTable", "Dresser", "Desk", "Shelf"),
               rooms={"bedroom": 2}, materials=("Plastic",)),
    ObjectSpec("CD", True, size_min=(0.12, 0.12, 0.004), size_max=(0.12, 0.12, 0.006),
               colors=_c("d8d8e8", "e8d8f0"), receptacles=_TABLES, rooms={"living_room": 1, "bedroom": 1},
               materials=("Plastic",), mass=0.02),
    ObjectSpec("TeddyBear", True, size_min=(0.22, 0.18, 0.28), size_max=(0.26, 0.2, 0.34),
               colors=_c("8b5a2b", "c8a070", "e8e0d0"), receptacles=("Bed", "Sofa", "ArmChair", "Shelf", "Dresser"),
               rooms={"bedroom": 2, "living_room": 0.5}, materials=("Fabric",)),
    ObjectSpec("Watch", True, size_min=(0.05, 0.2, 0.012), size_max=(0.06, 0.22, 0.015),
               colors=_c("3a2a1a", "c0c0c0"), receptacles=("SideTable", "Dresser", "Desk", "CoffeeTable"),
               rooms={"bedroom": 1}, materials=("Metal",), mass=0.05),
    ObjectSpec("Pen", True, size_min=(0.13, 0.012, 0.012), size_max=(0.15, 0.014, 0.014),
               colors=_c("1f4e79", "111111", "c0392b"), receptacles=("Desk", "SideTable", "Dresser", "DiningTable"),
               rooms={"bedroom": 1, "living_room": 0.5}, materials=("Plastic",), mass=0.02),
    ObjectSpec("SoapBar", True, size_min=(0.08, 0.05, 0.025), size_max=(0.1, 0.06, 0.03),
               colors=_c("f0e8d8", "e8c8d8", "c8e0c8"), receptacles=("CounterTop", "Sink", "Bathtub", "Shelf",
                                                                      "Toilet"),
               rooms={"bathroom": 2}, materials=("Soap",), mass=0.1),
    ObjectSpec("SoapBottle", True, size_min=(0.07, 0.07, 0.17), size_max=(0.08, 0.08, 0.21),
               colors=_c("4a90c8", "e06060", "f0d060", "60b080"), receptacles=("CounterTop", "Shelf", "Toilet",
                                                                                "Bathtub", "Sink"),
               rooms={"bathroom": 2.5, "kitchen": 1}, materials=("Plastic",)),
    ObjectSpec("ToiletPaper", True, size_min=(0.11, 0.11, 0.1), size_max=(0.12, 0.12, 0.11),
               colors=_c("f8f8f6"), receptacles=("Toilet", "Shelf", "CounterTop", "Cabinet"),
               rooms={"bathroom": 2}, materials=("Paper",), mass=0.1),
    ObjectSpec("SprayBottle", True, size_min=(0.08, 0.08, 0.23), size_max=(0.09, 0.09, 0.27),
               colors=_c("2a80c0", "40a060", "e07030"), receptacles=("CounterTop", "Shelf", "Toilet", "Bathtub"),
               rooms={"bathroom": 1.5, "kitchen": 0.5}, materials=("Plastic",)),
    ObjectSpec("Candle", True, size_min=(0.06, 0.06, 0.1), size_max=(0.08, 0.08, 0.15),
               colors=_c("f4ecd8", "c0392b", "e8d8a8"), receptacles=_TABLES + ("Toilet", "Bathtub"),
               rooms={"bathroom": 1.5, "living_room": 1, "bedroom": 0.5}, materials=("Wax",), mass=0.2),
    ObjectSpec("Towel", True, size_min=(0.25, 0.2, 0.05), size_max=(0.35, 0.25, 0.08),
               colors=_c("f0f0f0", "5a8ab0", "c07080", "80b090"), receptacles=("CounterTop", "Shelf", "Bathtub",
                                                                                "Toilet"),
               rooms={"bathroom": 2}, materials=("Fabric",), mass=0.3),
    ObjectSpec("HousePlant", True, size_min=(0.18, 0.18, 0.3), size_max=(0.24, 0.24, 0.4),
               colors=_c("3d7a3a", "4f8f3a"), receptacles=("CounterTop", "SideTable", "Shelf", "Dresser", "TVStand"),
               rooms={"living_room": 1, "bathroom": 0.5, "kitchen": 0.5}, materials=("Organic",), mass=1.0),
]}

CATALOGUE: dict[str, ObjectSpec] = {**FURNITURE, **SMALL}

RECEPTACLE_TYPES = tuple(t for t, s in FURNITURE.items() if s.receptacle)
PICKUPABLE_TYPES = tuple(t for t, s in SMALL.items() if s.pickupable)


def spec(object_type: str) -> ObjectSpec:
    """The catalogue entry of an AI2-THOR type; ``KeyError`` naming the known types otherwise."""
    if object_type not in CATALOGUE:
        raise KeyError(f"unknown object type {object_type!r}; known types: {sorted(CATALOGUE)}")
    return CATALOGUE[object_type]


def can_place(object_type: str, receptacle_type: str) -> bool:
    """Whether ``object_type`` may rest on or in ``receptacle_type`` (AI2-THOR-style restriction)."""
    return receptacle_type in spec(object_type).receptacles
