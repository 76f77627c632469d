"""Rich houses: generated houses with the statistics of real homes (docs/simulator.md, "Rich houses").

Real homes (the HM3D semantic scenes) have about 10 rooms and about 100 objects per house, many distractor
categories in every room, each goal category in one to three rooms, and rooms whose type a person can tell
from their contents. The procedural houses (``generate_house``) have 6 to 12 rooms and about 47 objects of 25
categories, a goal category in up to 6 rooms, and plain frontier exploration finds 94% of their goals. A rich
house is built from the same pieces (the floor plan of ``floorplan.py``, the room furnisher of ``furnish.py``)
with its own data:

- ``RICH_PARAMS``: a larger footprint (15-21 by 10-14 m) cut into 9 to 11 rooms of about 21 m² each.
- Room types: the four required ones, then at most three bedrooms and three bathrooms in all, a dining room,
  an office, a laundry room, a family room and up to two closets (``RICH_EXTRA_ROOM_TYPES``; the size ranks
  and door costs of the new types are rows of ``recipes.py``).
- ``RICH_ROOM_RECIPES``: per room type, the furniture of a real room of that type and many small and
  medium distractors (a kitchen: refrigerator, oven, sink, dishwasher, kitchen cabinet, counters, stool,
  trash can...).
- ``RICH_ON_RULES``: small items standing on a piece of furniture (a microwave and bottles on a counter,
  a lamp and a clock on a nightstand, books on a bookshelf, a monitor on a desk, a mirror above a sink).
  An item's footprint lies inside its host's; its height is its top above the floor, so the renderer
  draws it above the host's top (the world paints larger objects first, so the item keeps its cells).
- Goal rooms: before a house is furnished, each goal category is allowed in the rooms that need it (a bed
  in every bedroom) and in at most three rooms in all; the others drop its rules, so a goal category is
  in one to three rooms of a house when it is present.

``generate_rich_house(seed)`` is to the rich world what ``generate_house(seed)`` is to the procedural one;
it leaves the procedural houses as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.sim.generator import GOAL_CATEGORIES, GeneratorParams, HouseStyle, generate_house
from services.sim.generator.footprints import Candidate, Placed, boxes_overlap
from services.sim.generator.recipes import CHAIR_SIZE, FurnitureRule
from services.sim.house import House

RICH_PARAMS = GeneratorParams(
    footprint_long_range_m=(15.0, 21.0),
    footprint_short_range_m=(10.0, 14.0),
    room_count_range=(9, 11),
    room_area_per_room_range_m2=(15.0, 23.0),
)

RICH_REQUIRED_ROOM_TYPES = ("living room", "kitchen", "bathroom", "bedroom")
# (weight, how many extra rooms of this type at most): at most 3 bedrooms and 3 bathrooms, so beds and
# toilets stay in 1 to 3 rooms like the other goal categories.
RICH_EXTRA_ROOM_TYPES = {"bedroom": (2.0, 2), "bathroom": (1.3, 2), "dining room": (2.0, 1), "office": (1.4, 1),
                         "laundry room": (1.0, 1), "closet": (1.2, 2), "family room": (0.8, 1)}
MAX_GOAL_ROOMS = 3


@dataclass(frozen=True)
class OnRule:
    """A small item standing on a piece of furniture of one of the ``hosts`` categories in the room.

    ``sizes`` are (width along the host, depth, height above the host's top) in metres; ``at_back`` puts
    the item against the host's back, the side at the wall (a mirror above a sink, cushions on a couch).
    """

    category: str
    sizes: tuple[tuple[float, float, float], ...]
    hosts: tuple[str, ...]
    probability: float = 1.0
    count: tuple[int, int] = (1, 1)
    at_back: bool = False


R = FurnitureRule
O = OnRule  # noqa: E741
RICH_ROOM_RECIPES: dict[str, tuple[FurnitureRule, ...]] = {
    "living room": (
        R("couch", ((2.0, 0.9, 0.85), (2.2, 0.95, 0.85), (1.8, 0.85, 0.8))),
        R("tv", ((1.2, 0.3, 1.2), (1.0, 0.3, 1.1)), 0.85, placement="opposite", anchor="couch"),
        R("coffee table", ((1.0, 0.55, 0.45), (0.8, 0.5, 0.45)), 0.85, placement="front", anchor="couch",
          gap_m=0.4, keep_center_clear=False),
        R("side table", ((0.45, 0.45, 0.55),), 0.7, count=(1, 2), placement="beside", anchor="couch"),
        R("armchair", ((0.8, 0.8, 0.9),), 0.6, count=(1, 2)),
        R("fireplace", ((1.4, 0.5, 1.1), (1.2, 0.45, 1.0)), 0.35),
        R("bookshelf", ((1.0, 0.35, 1.8), (0.8, 0.35, 1.6)), 0.6),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.85, count=(1, 2), placement="corner"),
        R("lamp", ((0.4, 0.4, 1.5),), 0.5, placement="corner"),
        R("speaker", ((0.3, 0.3, 1.0),), 0.3, placement="corner"),
        R("piano", ((1.5, 0.6, 1.2),), 0.1),
        R("cabinet", ((1.0, 0.45, 0.8),), 0.3),
        R("ottoman", ((0.6, 0.6, 0.45),), 0.25),
        R("chair", (CHAIR_SIZE,), 0.2),
    ),
    "kitchen": (
        R("refrigerator", ((0.8, 0.7, 1.8), (0.7, 0.7, 1.75)), placement="corner"),
        R("kitchen counter", ((1.6, 0.6, 0.9), (1.2, 0.6, 0.9), (2.0, 0.6, 0.9)), count=(1, 2)),
        R("sink", ((0.8, 0.6, 0.9),)),
        R("oven", ((0.6, 0.6, 0.9),)),
        R("dishwasher", ((0.6, 0.6, 0.85),), 0.6, placement="beside", anchor="sink"),
        R("kitchen cabinet", ((0.8, 0.45, 0.9), (0.6, 0.45, 0.9)), 0.85, count=(1, 3)),
        R("stool", ((0.4, 0.4, 0.75),), 0.4, placement="front", anchor="kitchen counter", keep_center_clear=False),
        R("dining table", ((1.2, 0.8, 0.75), (0.9, 0.9, 0.75)), 0.25, placement="table", chairs=(2, 4),
          keep_center_clear=False),
        R("trash can", ((0.35, 0.35, 0.6),), 0.6, placement="corner"),
        R("stool", ((0.4, 0.4, 0.65),), 0.2),
        R("potted plant", ((0.35, 0.35, 0.6),), 0.1, placement="corner"),
    ),
    "bathroom": (
        R("toilet", ((0.45, 0.7, 0.75),)),
        R("sink", ((0.6, 0.45, 0.85), (0.5, 0.4, 0.85))),
        R("bathtub", ((1.7, 0.75, 0.55), (1.5, 0.7, 0.55)), 0.5, placement="corner", one_of="bath"),
        R("shower", ((0.9, 0.9, 2.0), (0.8, 0.8, 2.0)), 0.5, placement="corner", one_of="bath"),
        R("towel", ((0.6, 0.1, 1.2),), 0.8, count=(1, 2)),
        R("shelf", ((0.6, 0.3, 1.5),), 0.25),
        R("cabinet", ((0.6, 0.35, 0.8),), 0.4),
        R("trash can", ((0.3, 0.3, 0.4),), 0.5, placement="corner"),
        R("laundry basket", ((0.45, 0.35, 0.5),), 0.2, placement="corner"),
    ),
    "bedroom": (
        R("bed", ((1.6, 2.0, 0.6), (1.8, 2.05, 0.6), (0.9, 2.0, 0.55)), keep_center_clear=False,
          sideways_ok=True),
        R("nightstand", ((0.45, 0.4, 0.55),), 0.9, count=(1, 2), placement="beside", anchor="bed"),
        R("wardrobe", ((1.2, 0.6, 2.0), (1.0, 0.6, 2.0)), 0.8),
        R("dresser", ((1.0, 0.5, 0.9),), 0.6),
        R("shelf", ((0.8, 0.3, 1.6),), 0.25),
        R("bench", ((1.0, 0.4, 0.45),), 0.2, placement="front", anchor="bed", gap_m=0.1, keep_center_clear=False),
        R("tv", ((1.0, 0.3, 1.1),), 0.2, placement="opposite", anchor="bed"),
        R("desk", ((1.2, 0.6, 0.75),), 0.2),
        R("chair", (CHAIR_SIZE,), 0.3),
        R("mirror", ((0.5, 0.1, 1.6),), 0.35),
        R("lamp", ((0.35, 0.35, 1.5),), 0.25, placement="corner"),
        R("laundry basket", ((0.45, 0.35, 0.5),), 0.25, placement="corner"),
        R("potted plant", ((0.4, 0.4, 0.8),), 0.1, placement="corner"),
    ),
    "dining room": (
        R("dining table", ((1.6, 0.9, 0.75), (1.4, 0.85, 0.75), (1.2, 0.8, 0.75), (0.9, 0.9, 0.75)),
          placement="table", chairs=(4, 6), keep_center_clear=False),
        R("sideboard", ((1.4, 0.45, 0.9), (1.0, 0.45, 0.9)), 0.7),
        R("china cabinet", ((1.0, 0.45, 1.8),), 0.4),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.7, count=(1, 2), placement="corner"),
        R("lamp", ((0.4, 0.4, 1.5),), 0.2, placement="corner"),
    ),
    "family room": (
        R("couch", ((2.0, 0.9, 0.85), (1.8, 0.85, 0.8))),
        R("tv", ((1.2, 0.3, 1.2), (1.0, 0.3, 1.1)), 0.7, placement="opposite", anchor="couch"),
        R("coffee table", ((1.0, 0.55, 0.45),), 0.6, placement="front", anchor="couch", gap_m=0.4,
          keep_center_clear=False),
        R("side table", ((0.45, 0.45, 0.55),), 0.5, placement="beside", anchor="couch"),
        R("game console", ((0.4, 0.3, 0.5),), 0.4, placement="beside", anchor="tv"),
        R("speaker", ((0.3, 0.3, 1.0),), 0.3, placement="corner"),
        R("bean bag", ((0.8, 0.8, 0.6),), 0.3, placement="corner"),
        R("toy box", ((0.7, 0.45, 0.5),), 0.35),
        R("bookshelf", ((1.0, 0.35, 1.8),), 0.4),
        R("armchair", ((0.8, 0.8, 0.9),), 0.3),
        R("lamp", ((0.4, 0.4, 1.5),), 0.4, placement="corner"),
        R("potted plant", ((0.5, 0.5, 1.0),), 0.4, placement="corner"),
    ),
    "office": (
        R("desk", ((1.4, 0.7, 0.75), (1.2, 0.6, 0.75))),
        R("office chair", ((0.55, 0.55, 0.95),), placement="front", anchor="desk", keep_center_clear=False),
        R("computer", ((0.2, 0.45, 0.45),), 0.6, placement="beside", anchor="desk"),
        R("bookshelf", ((1.0, 0.35, 1.8), (0.8, 0.35, 1.8)), 0.8, count=(1, 2)),
        R("filing cabinet", ((0.5, 0.6, 1.0),), 0.5),
        R("whiteboard", ((1.2, 0.08, 1.8),), 0.2),
        R("potted plant", ((0.5, 0.5, 1.0), (0.4, 0.4, 0.8)), 0.4, placement="corner"),
        R("armchair", ((0.8, 0.8, 0.9),), 0.2),
        R("couch", ((1.8, 0.85, 0.8),), 0.1),
        R("trash can", ((0.3, 0.3, 0.4),), 0.4, placement="corner"),
    ),
    "laundry room": (
        R("washing machine", ((0.6, 0.6, 0.85),)),
        R("dryer", ((0.6, 0.6, 0.85),), 0.8, placement="beside", anchor="washing machine"),
        R("sink", ((0.6, 0.5, 0.85),), 0.5),
        R("shelf", ((0.9, 0.35, 1.8),), 0.6),
        R("laundry basket", ((0.45, 0.35, 0.5),), 0.7, placement="corner"),
        R("ironing board", ((1.2, 0.35, 0.9),), 0.3),
        R("cabinet", ((0.8, 0.45, 0.9),), 0.4),
        R("broom", ((0.25, 0.25, 1.3),), 0.4, placement="corner"),
    ),
    "closet": (
        R("clothes", ((1.2, 0.55, 1.7), (1.0, 0.5, 1.6)), count=(1, 2)),
        R("shelf", ((0.9, 0.35, 1.8),), 0.7),
        R("box", ((0.5, 0.4, 0.4), (0.4, 0.35, 0.3)), 0.7, count=(1, 3)),
        R("shoe rack", ((0.8, 0.3, 0.5),), 0.5),
        R("suitcase", ((0.45, 0.25, 0.7),), 0.4),
        R("mirror", ((0.5, 0.1, 1.6),), 0.3),
        R("laundry basket", ((0.45, 0.35, 0.5),), 0.3, placement="corner"),
    ),
    "hallway": (
        R("shoe rack", ((0.8, 0.3, 0.5),), 0.5),
        R("coat rack", ((0.4, 0.4, 1.7),), 0.4, placement="corner"),
        R("console table", ((1.0, 0.35, 0.8),), 0.4),
        R("bench", ((1.0, 0.35, 0.45),), 0.3),
        R("potted plant", ((0.4, 0.4, 0.9), (0.5, 0.5, 1.0)), 0.4, placement="corner"),
        R("umbrella stand", ((0.25, 0.25, 0.6),), 0.2, placement="corner"),
        R("mirror", ((0.6, 0.08, 1.6),), 0.2),
    ),
}
RICH_ON_RULES: dict[str, tuple[OnRule, ...]] = {
    "living room": (
        O("cushion", ((0.4, 0.15, 0.3),), ("couch", "armchair"), 0.85, count=(1, 4), at_back=True),
        O("book", ((0.2, 0.15, 0.25),), ("bookshelf", "coffee table"), 0.8, count=(2, 5)),
        O("vase", ((0.15, 0.15, 0.3),), ("coffee table", "side table", "fireplace", "cabinet"), 0.6, count=(1, 2)),
        O("picture frame", ((0.2, 0.08, 0.25),), ("side table", "fireplace", "cabinet", "bookshelf"), 0.4,
          at_back=True),
        O("candle", ((0.1, 0.1, 0.2),), ("coffee table", "fireplace"), 0.3),
        O("lamp", ((0.25, 0.25, 0.45),), ("side table",), 0.6),
        O("remote control", ((0.18, 0.1, 0.05),), ("coffee table",), 0.4),
        O("clock", ((0.25, 0.1, 0.3),), ("fireplace", "bookshelf"), 0.3, at_back=True),
    ),
    "kitchen": (
        O("microwave", ((0.5, 0.35, 0.3),), ("kitchen counter",), 0.8, at_back=True),
        O("jar", ((0.12, 0.12, 0.2),), ("kitchen counter", "kitchen cabinet"), 0.5, count=(1, 3)),
        O("fruit bowl", ((0.3, 0.3, 0.15),), ("kitchen counter", "dining table"), 0.3),
        O("bottle", ((0.12, 0.12, 0.3),), ("kitchen counter", "dining table"), 0.85, count=(1, 4)),
        O("knife block", ((0.15, 0.2, 0.3),), ("kitchen counter",), 0.3, at_back=True),
        O("paper towel", ((0.15, 0.15, 0.3),), ("kitchen counter",), 0.3),
        O("coffee maker", ((0.25, 0.25, 0.35),), ("kitchen counter",), 0.5, at_back=True),
        O("toaster", ((0.3, 0.2, 0.2),), ("kitchen counter",), 0.4),
        O("kettle", ((0.2, 0.2, 0.25),), ("kitchen counter", "oven"), 0.4),
        O("bowl", ((0.22, 0.22, 0.1),), ("kitchen counter", "dining table"), 0.5),
        O("cup", ((0.12, 0.12, 0.12),), ("kitchen counter", "dining table"), 0.4, count=(1, 2)),
    ),
    "bathroom": (
        O("mirror", ((0.5, 0.1, 0.8),), ("sink",), 0.85, at_back=True),
        O("soap", ((0.1, 0.1, 0.15),), ("sink",), 0.6),
        O("toothbrush", ((0.1, 0.1, 0.18),), ("sink",), 0.4),
        O("towel", ((0.4, 0.3, 0.1),), ("bathtub", "cabinet"), 0.3),
        O("bottle", ((0.12, 0.12, 0.25),), ("bathtub", "cabinet", "sink", "shelf"), 0.6, count=(1, 3)),
        O("toilet paper", ((0.12, 0.12, 0.12),), ("cabinet", "toilet", "shelf"), 0.5),
    ),
    "bedroom": (
        O("pillow", ((0.5, 0.3, 0.15),), ("bed",), 0.95, count=(1, 3), at_back=True),
        O("blanket", ((0.8, 0.6, 0.08),), ("bed",), 0.3),
        O("stuffed animal", ((0.25, 0.2, 0.25),), ("bed", "dresser"), 0.15),
        O("lamp", ((0.25, 0.25, 0.45),), ("nightstand", "dresser", "desk"), 0.85, count=(1, 2)),
        O("clock", ((0.15, 0.1, 0.15),), ("nightstand", "dresser"), 0.35),
        O("book", ((0.2, 0.15, 0.05),), ("nightstand", "desk", "shelf"), 0.5, count=(1, 3)),
        O("tissue box", ((0.22, 0.12, 0.1),), ("nightstand", "dresser"), 0.2),
        O("clothes", ((0.5, 0.4, 0.1),), ("bed", "chair", "dresser"), 0.3),
        O("mirror", ((0.6, 0.1, 0.8),), ("dresser",), 0.4, at_back=True),
        O("laptop", ((0.35, 0.25, 0.05),), ("desk",), 0.4),
    ),
    "dining room": (
        O("vase", ((0.15, 0.15, 0.35),), ("dining table", "sideboard", "china cabinet"), 0.7),
        O("bowl", ((0.25, 0.25, 0.1),), ("dining table", "sideboard"), 0.5),
        O("plate", ((0.25, 0.25, 0.05),), ("dining table",), 0.5, count=(2, 4)),
        O("cup", ((0.12, 0.12, 0.12),), ("dining table",), 0.4, count=(1, 3)),
        O("candle", ((0.1, 0.1, 0.25),), ("dining table", "sideboard"), 0.4, count=(1, 2)),
        O("bottle", ((0.12, 0.12, 0.3),), ("dining table", "sideboard"), 0.3),
    ),
    "family room": (
        O("cushion", ((0.4, 0.15, 0.3),), ("couch", "armchair"), 0.8, count=(1, 3), at_back=True),
        O("toy", ((0.2, 0.2, 0.2),), ("toy box", "coffee table"), 0.6, count=(1, 4)),
        O("lamp", ((0.25, 0.25, 0.45),), ("side table",), 0.6),
        O("book", ((0.2, 0.15, 0.25),), ("bookshelf",), 0.6, count=(1, 3)),
        O("remote control", ((0.18, 0.1, 0.05),), ("coffee table",), 0.4),
    ),
    "office": (
        O("monitor", ((0.55, 0.2, 0.45),), ("desk",), 0.9, at_back=True),
        O("keyboard", ((0.45, 0.15, 0.04),), ("desk",), 0.7),
        O("lamp", ((0.2, 0.2, 0.45),), ("desk", "filing cabinet"), 0.4),
        O("book", ((0.2, 0.15, 0.25),), ("bookshelf", "desk"), 0.85, count=(2, 4)),
        O("pen holder", ((0.1, 0.1, 0.12),), ("desk",), 0.4),
        O("box", ((0.35, 0.3, 0.25),), ("bookshelf", "filing cabinet"), 0.3),
        O("printer", ((0.45, 0.35, 0.25),), ("filing cabinet", "desk"), 0.3),
    ),
    "laundry room": (
        O("detergent", ((0.2, 0.15, 0.3),), ("washing machine", "dryer", "shelf"), 0.6),
        O("towel", ((0.4, 0.3, 0.1),), ("dryer", "washing machine", "cabinet"), 0.4),
        O("basket", ((0.4, 0.3, 0.25),), ("shelf", "cabinet"), 0.4),
        O("iron", ((0.25, 0.15, 0.15),), ("ironing board",), 0.7),
        O("bottle", ((0.12, 0.12, 0.3),), ("shelf", "cabinet", "washing machine"), 0.5, count=(1, 3)),
    ),
    "closet": (
        O("box", ((0.35, 0.3, 0.25),), ("shelf",), 0.6, count=(1, 3)),
        O("shoes", ((0.3, 0.25, 0.12),), ("shoe rack",), 0.5, count=(1, 2)),
        O("hat", ((0.25, 0.25, 0.12),), ("shelf", "shoe rack"), 0.3),
    ),
    "hallway": (
        O("vase", ((0.15, 0.15, 0.3),), ("console table",), 0.5),
        O("lamp", ((0.25, 0.25, 0.45),), ("console table",), 0.4),
        O("key bowl", ((0.2, 0.2, 0.08),), ("console table", "shoe rack"), 0.3),
        O("shoes", ((0.3, 0.25, 0.12),), ("shoe rack",), 0.6, count=(1, 2)),
    ),
}
del R, O

ON_ITEM_INSET_M = 0.03  # an item stays this far inside its host's outline
ON_ITEM_GAP_M = 0.03  # and this far from the other items on it
ON_ITEM_ATTEMPTS = 12


def goal_typicality(room_type: str, category: str) -> float:
    """How surely a room of this type holds the category by its recipe: the highest probability of a rule
    that places it (a table rule with chairs places chairs); 0 if none does."""
    best = 0.0
    for rule in RICH_ROOM_RECIPES.get(room_type, ()):
        if rule.category == category or (category == "chair" and rule.placement == "table" and rule.chairs[1] > 0):
            best = max(best, rule.probability)
    return best


def goal_rooms_allowed(rng: np.random.Generator, types: list[str]) -> list[frozenset[str]]:
    """Per room, the goal categories its recipe may place: every room that requires one keeps it, and the
    optional ones are drawn (weighted by their probability, without replacement) up to MAX_GOAL_ROOMS."""
    allowed: list[set[str]] = [set() for _ in types]
    for category in GOAL_CATEGORIES:
        weights = np.array([goal_typicality(t, category) for t in types])
        required = [k for k in range(len(types)) if weights[k] >= 1.0]
        optional = [k for k in range(len(types)) if 0.0 < weights[k] < 1.0]
        room_left = max(0, MAX_GOAL_ROOMS - len(required))
        if optional and room_left:
            w = weights[optional]
            chosen = rng.choice(optional, size=min(room_left, len(optional)), replace=False, p=w / w.sum())
            required += [int(k) for k in chosen]
        for k in required:  # never more than MAX_GOAL_ROOMS: RICH_EXTRA_ROOM_TYPES caps the rooms that need one
            allowed[k].add(category)
    return [frozenset(a) for a in allowed]


def room_recipe(room_type: str, allowed_goals: frozenset[str]) -> tuple[FurnitureRule, ...]:
    """The room's recipe without the goal categories it may not hold (a table without its chairs goes too)."""
    def keep(rule: FurnitureRule) -> bool:
        if rule.category in GOAL_CATEGORIES and rule.category not in allowed_goals:
            return False
        return not (rule.placement == "table" and rule.chairs[1] > 0 and "chair" not in allowed_goals)

    return tuple(rule for rule in RICH_ROOM_RECIPES.get(room_type, ()) if keep(rule))


def _item_on(rng: np.random.Generator, host: Placed, category: str, size: tuple[float, float, float],
             at_back: bool, taken: list[Placed]) -> Placed | None:
    """An item of (width, depth, height above the top) inside the host's footprint, clear of the items on it."""
    w, d, h = size
    room_w, room_d = host.width_m - w - 2 * ON_ITEM_INSET_M, host.depth_m - d - 2 * ON_ITEM_INSET_M
    if room_w < 0 or room_d < 0:
        return None
    along = np.array([math.cos(host.yaw), math.sin(host.yaw)])
    front = np.array([-along[1], along[0]])  # into the room, for a piece against a wall
    for _ in range(ON_ITEM_ATTEMPTS):
        u = rng.uniform(-room_w / 2, room_w / 2)
        v = -room_d / 2 if at_back else rng.uniform(-room_d / 2, room_d / 2)
        c = np.array(host.center) + along * u + front * v
        center = (round(float(c[0]), 3), round(float(c[1]), 3))
        box = Candidate(center, w, d, host.yaw, None, 0.0).box()
        if any(boxes_overlap(box, q.box, ON_ITEM_GAP_M) for q in taken):
            continue
        return Placed(category, center, w, d, round(host.height_m + h, 2), host.yaw, box)
    return None


def place_items_on(rng: np.random.Generator, placed: list[Placed], rules: tuple[OnRule, ...]) -> list[Placed]:
    """The room's small items on its furniture, by its on-rules in order."""
    items: list[Placed] = []
    on_host: dict[int, list[Placed]] = {}
    for rule in rules:
        if rng.random() >= rule.probability:
            continue
        hosts = [k for k, q in enumerate(placed) if q.category in rule.hosts]
        for _ in range(int(rng.integers(rule.count[0], rule.count[1] + 1))):
            if not hosts:
                break
            k = hosts[int(rng.integers(len(hosts)))]
            size = rule.sizes[int(rng.integers(len(rule.sizes)))]
            item = _item_on(rng, placed[k], rule.category, size, rule.at_back, on_host.setdefault(k, []))
            if item is None:
                continue
            on_host[k].append(item)
            items.append(item)
    return items


def _rich_recipes(rng: np.random.Generator, types: list[str]) -> list[tuple[FurnitureRule, ...]]:
    return [room_recipe(t, allowed) for t, allowed in zip(types, goal_rooms_allowed(rng, types))]


RICH_STYLE = HouseStyle(
    required_room_types=RICH_REQUIRED_ROOM_TYPES, extra_room_types=RICH_EXTRA_ROOM_TYPES, recipes=_rich_recipes,
    extras=lambda rng, placed, room_type: place_items_on(rng, placed, RICH_ON_RULES.get(room_type, ())))


def generate_rich_house(seed: int, name: str | None = None, params: GeneratorParams = RICH_PARAMS) -> House:
    """A rich house (module docstring), the same for the same seed, that passes validate_house."""
    return generate_house(seed, name or f"rich-{seed}", params, RICH_STYLE)
