"""What the generator's rooms are and hold: room-type statistics (sizes, how many of each type, what doors
cost) and the furniture recipe of each room type.

The ObjectNav goal categories live mostly in their typical rooms, so a room is recognisable from its contents
(services/sim/generator.py says why that matters).
"""

from __future__ import annotations

from dataclasses import dataclass

# Larger rank = tends to get a larger room (bathrooms and bedrooms are the smaller rooms). The family room and the
# closet are rooms of the rich houses only (services/sim/generator/rich.py), as are their rows below.
ROOM_SIZE_RANK = {"living room": 14.0, "dining room": 7.0, "kitchen": 6.0, "bedroom": 4.5, "office": 3.5,
                  "laundry room": 2.0, "bathroom": 1.0, "family room": 6.5,
                  "closet": 0.5}
ROOM_SIZE_RANK_NOISE = 1.3
REQUIRED_ROOM_TYPES = ("living room", "kitchen", "bathroom", "bedroom")
# (weight, how many extra rooms of this type at most) for rooms beyond the required four.
EXTRA_ROOM_TYPES = {"bedroom": (3.0, 3), "bathroom": (1.3, 2), "dining room": (1.6, 1), "office": (1.2, 1),
                    "laundry room": (0.7, 1)}
# Cost of walking through a room when doors are chosen: cheap rooms become hubs, dear ones leaves.
DOOR_PASS_COST = {"hallway": 0.0, "living room": 1.0, "dining room": 1.2, "kitchen": 1.6, "office": 2.5,
                  "bedroom": 3.0, "laundry room": 6.0, "bathroom": 8.0, "family room": 1.2, "closet": 8.0}
DOOR_COST_NOISE = 0.8
DOOR_PAIR_PENALTY = {frozenset({"kitchen", "bathroom"}): 3.0, frozenset({"kitchen", "bedroom"}): 2.0,
                     frozenset({"kitchen", "laundry room"}): -1.0, frozenset({"dining room", "kitchen"}): -0.5,
                     frozenset({"closet", "bedroom"}): -1.0, frozenset({"closet", "kitchen"}): 2.0}
EXTRA_DOOR_ROOM_TYPES = frozenset({"hallway", "living room", "dining room", "kitchen", "office", "family room"})


@dataclass(frozen=True)
class FurnitureRule:
    """One line of a room recipe.

    ``sizes`` lists (width along the wall, depth into the room, height) variants in metres; the
    object's ``size`` is (width, depth) and its yaw runs along the wall, its front facing the room.
    Placements: ``wall`` (anywhere along a wall), ``corner``, ``beside`` / ``front`` / ``opposite``
    an anchor category already placed in the room, ``table`` (a table in the centre with chairs
    around it and a free corridor, or against a wall if the centre is too small).
    Rules sharing a ``one_of`` key are alternatives: one of them is drawn by probability.
    """

    category: str
    sizes: tuple[tuple[float, float, float], ...]
    probability: float = 1.0
    count: tuple[int, int] = (1, 1)
    placement: str = "wall"
    anchor: str | None = None
    gap_m: float = 0.12
    keep_center_clear: bool = True
    sideways_ok: bool = False
    chairs: tuple[int, int] = (0, 0)
    one_of: str | None = None


CHAIR_SIZE = (0.48, 0.48, 0.9)
R = FurnitureRule
ROOM_RECIPES: dict[str, tuple[FurnitureRule, ...]] = {
    "living room": (
        R("couch", ((2.0, 0.9, 0.85), (2.2, 0.95, 0.85), (1.8, 0.85, 0.8))),
        R("tv", ((1.2, 0.3, 1.2), (1.0, 0.3, 1.1)), 0.9, placement="opposite", anchor="couch"),
        R("coffee table", ((1.0, 0.55, 0.45), (0.8, 0.5, 0.45)), 0.8, placement="front", anchor="couch",
          gap_m=0.4, keep_center_clear=False),
        R("armchair", ((0.8, 0.8, 0.9),), 0.6, count=(1, 2)),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.85, count=(1, 2), placement="corner"),
        R("bookshelf", ((1.0, 0.35, 1.8), (0.8, 0.35, 1.6)), 0.5),
        R("lamp", ((0.4, 0.4, 1.5),), 0.4, placement="corner"),
        R("chair", (CHAIR_SIZE,), 0.15),
    ),
    "kitchen": (
        R("refrigerator", ((0.8, 0.7, 1.8), (0.7, 0.7, 1.75)), placement="corner"),
        R("kitchen counter", ((1.6, 0.6, 0.9), (1.2, 0.6, 0.9), (2.0, 0.6, 0.9)), count=(1, 2)),
        R("sink", ((0.8, 0.6, 0.9),)),
        R("oven", ((0.6, 0.6, 0.9),)),
        R("dining table", ((1.2, 0.8, 0.75), (0.9, 0.9, 0.75)), 0.35, placement="table", chairs=(2, 4),
          keep_center_clear=False),
        R("dishwasher", ((0.6, 0.6, 0.85),), 0.4, placement="beside", anchor="sink"),
        R("microwave", ((0.5, 0.4, 1.1),), 0.7),
        R("cabinet", ((0.8, 0.45, 0.9),), 0.4),
        R("trash can", ((0.35, 0.35, 0.6),), 0.4, placement="corner"),
        R("potted plant", ((0.35, 0.35, 0.6),), 0.08, placement="corner"),
    ),
    "bathroom": (
        R("toilet", ((0.45, 0.7, 0.75),)),
        R("sink", ((0.6, 0.45, 0.85), (0.5, 0.4, 0.85))),
        R("bathtub", ((1.7, 0.75, 0.55), (1.5, 0.7, 0.55)), 0.5, placement="corner", one_of="bath"),
        R("shower", ((0.9, 0.9, 2.0), (0.8, 0.8, 2.0)), 0.5, placement="corner", one_of="bath"),
        R("towel", ((0.6, 0.1, 1.2),), 0.7),
        R("cabinet", ((0.6, 0.35, 0.8),), 0.3),
        R("trash can", ((0.3, 0.3, 0.4),), 0.3, placement="corner"),
    ),
    "bedroom": (
        R("bed", ((1.6, 2.0, 0.6), (1.8, 2.05, 0.6), (0.9, 2.0, 0.55)), keep_center_clear=False,
          sideways_ok=True),
        R("nightstand", ((0.45, 0.4, 0.55),), 0.9, count=(1, 2), placement="beside", anchor="bed"),
        R("wardrobe", ((1.2, 0.6, 2.0), (1.0, 0.6, 2.0)), 0.8),
        R("dresser", ((1.0, 0.5, 0.9),), 0.4),
        R("tv", ((1.0, 0.3, 1.1),), 0.15, placement="opposite", anchor="bed"),
        R("chair", (CHAIR_SIZE,), 0.3),
        R("desk", ((1.2, 0.6, 0.75),), 0.2),
        R("lamp", ((0.35, 0.35, 1.5),), 0.3, placement="corner"),
        R("potted plant", ((0.4, 0.4, 0.8),), 0.08, placement="corner"),
    ),
    "dining room": (
        R("dining table", ((1.6, 0.9, 0.75), (1.4, 0.85, 0.75), (1.2, 0.8, 0.75), (0.9, 0.9, 0.75)),
          placement="table", chairs=(4, 6), keep_center_clear=False),
        R("cabinet", ((1.4, 0.45, 0.9), (1.0, 0.45, 0.9)), 0.6),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.7, count=(1, 2), placement="corner"),
        R("lamp", ((0.4, 0.4, 1.5),), 0.2, placement="corner"),
    ),
    "office": (
        R("desk", ((1.4, 0.7, 0.75), (1.2, 0.6, 0.75))),
        R("chair", ((0.55, 0.55, 0.95),), placement="front", anchor="desk", keep_center_clear=False),
        R("computer", ((0.2, 0.45, 0.45),), 0.9, placement="beside", anchor="desk"),
        R("bookshelf", ((1.0, 0.35, 1.8), (0.8, 0.35, 1.8)), 0.8, count=(1, 2)),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.6, placement="corner"),
        R("filing cabinet", ((0.5, 0.6, 1.0),), 0.4),
        R("armchair", ((0.8, 0.8, 0.9),), 0.2),
    ),
    "laundry room": (
        R("washing machine", ((0.6, 0.6, 0.85),)),
        R("dryer", ((0.6, 0.6, 0.85),), 0.8, placement="beside", anchor="washing machine"),
        R("sink", ((0.6, 0.5, 0.85),), 0.6),
        R("shelf", ((0.9, 0.35, 1.8),), 0.5),
        R("laundry basket", ((0.45, 0.35, 0.5),), 0.5, placement="corner"),
    ),
    "hallway": (
        R("potted plant", ((0.4, 0.4, 0.9), (0.5, 0.5, 1.0)), 0.5, placement="corner"),
        R("shoe rack", ((0.8, 0.3, 0.5),), 0.5),
        R("coat rack", ((0.4, 0.4, 1.7),), 0.3, placement="corner"),
        R("cabinet", ((0.8, 0.35, 0.8),), 0.2),
    ),
}
del R
