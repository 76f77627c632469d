"""Procedural houses from a seed (DESIGN section 4, worlds (a)).

The project asks whether semantic cues from objects help a robot find a goal object (LFG, paper
sections 4-5), so a generated house must make its rooms recognisable from their contents: each room
type has its own furniture with realistic frequencies and sizes, and the ObjectNav goal categories
(chair, couch, potted plant, bed, toilet, tv) live mostly in their typical rooms.

Pipeline: a rectangular footprint is cut into rectangular rooms (a hallway layout or recursive
guillotine splits), room types are matched to room sizes, doors are put on shared walls along a
cheapest spanning tree of the adjacency graph (bathrooms and bedrooms prefer to be leaves), and
furniture is placed against walls by per-type recipes, keeping door approaches, a central area and
a robot-sized path to every door and object free (checked on a 5 cm raster per room).

Houses are 12-20 by 9-14 m with 6-12 rooms. In the first, smaller houses (9-16 by 7-12 m, 5-9 rooms)
nearest-frontier exploration found 99% of the goals, which left semantic guidance nothing to win.

Layout coordinates are integer ticks of 5 cm, so rooms that share a wall share its coordinates
exactly; room polygons also carry the T-junction vertices of neighbouring walls, so every shared
wall piece is an edge of both rooms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from shared.geometry import wrap_angle

from services.sim.house import Door, House, HouseObject, Room, validate_house

TICK_M = 0.05
GOAL_CATEGORIES = ("chair", "couch", "potted plant", "bed", "toilet", "tv")


class HouseGenerationError(ValueError):
    """No valid house could be built for these parameters."""


@dataclass(frozen=True)
class GeneratorParams:
    """Knobs of the generator; lengths in metres."""

    footprint_long_range_m: tuple[float, float] = (12.0, 20.0)
    footprint_short_range_m: tuple[float, float] = (9.0, 14.0)
    room_count_range: tuple[int, int] = (6, 12)
    room_area_per_room_range_m2: tuple[float, float] = (12.0, 22.0)
    min_room_side_m: float = 2.5
    hallway_probability: float = 0.4
    hallway_width_range_m: tuple[float, float] = (1.5, 1.8)
    door_width_range_m: tuple[float, float] = (0.9, 1.0)
    door_corner_clearance_m: float = 0.3
    door_clear_depth_m: float = 1.2
    door_clear_side_margin_m: float = 0.1
    extra_door_probability: float = 0.3
    wall_gap_m: float = 0.05
    object_gap_m: float = 0.1
    robot_radius_m: float = 0.18
    inflation_slack_m: float = 0.1
    object_reach_m: float = 0.5
    door_approach_m: float = 0.5
    table_corridor_m: float = 0.8
    center_clear_fraction: float = 0.35
    size_jitter_fraction: float = 0.08
    placement_attempts: int = 40
    layout_attempts: int = 200
    cut_longer_side_probability: float = 0.85
    center_clear_wall_band_m: float = 1.1
    scan_step_m: float = 0.1
    furnish_attempts: int = 4
    type_swap_proposals: int = 30
    type_swap_area_ratio: float = 1.5
    narrow_room_side_m: float = 3.2

    def __post_init__(self) -> None:
        most = 1 + len(REQUIRED_ROOM_TYPES) + sum(cap for _, cap in EXTRA_ROOM_TYPES.values())  # 1: a hallway
        if self.room_count_range[1] > most:
            raise ValueError(f"room_count_range {self.room_count_range}: the room types allow {most} rooms at most")


# ----------------------------------------------------------------------------------------------------
# Room statistics

# Larger rank = tends to get a larger room (bathrooms and bedrooms are the smaller rooms).
ROOM_SIZE_RANK = {"living room": 14.0, "dining room": 7.0, "kitchen": 6.0, "bedroom": 4.5, "office": 3.5,
                  "laundry room": 2.0, "bathroom": 1.0}
ROOM_SIZE_RANK_NOISE = 1.3
REQUIRED_ROOM_TYPES = ("living room", "kitchen", "bathroom", "bedroom")
# (weight, how many extra rooms of this type at most) for rooms beyond the required four.
EXTRA_ROOM_TYPES = {"bedroom": (3.0, 3), "bathroom": (1.3, 2), "dining room": (1.6, 1), "office": (1.2, 1),
                    "laundry room": (0.7, 1)}
# Cost of walking through a room when doors are chosen: cheap rooms become hubs, dear ones leaves.
DOOR_PASS_COST = {"hallway": 0.0, "living room": 1.0, "dining room": 1.2, "kitchen": 1.6, "office": 2.5,
                  "bedroom": 3.0, "laundry room": 6.0, "bathroom": 8.0}
DOOR_COST_NOISE = 0.8
DOOR_PAIR_PENALTY = {frozenset({"kitchen", "bathroom"}): 3.0, frozenset({"kitchen", "bedroom"}): 2.0,
                     frozenset({"kitchen", "laundry room"}): -1.0, frozenset({"dining room", "kitchen"}): -0.5}
EXTRA_DOOR_ROOM_TYPES = frozenset({"hallway", "living room", "dining room", "kitchen", "office"})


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


# ----------------------------------------------------------------------------------------------------
# Layout in ticks


@dataclass(frozen=True)
class _Rect:
    """Axis-aligned room rectangle in integer ticks of TICK_M."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def w(self) -> int:
        return self.x1 - self.x0

    @property
    def h(self) -> int:
        return self.y1 - self.y0

    @property
    def area(self) -> int:
        return self.w * self.h

    def transposed(self) -> "_Rect":
        return _Rect(self.y0, self.x0, self.y1, self.x1)

    def metres(self) -> tuple[float, float, float, float]:
        return (_m(self.x0), _m(self.y0), _m(self.x1), _m(self.y1))


def _ticks(length_m: float) -> int:
    return int(round(length_m / TICK_M))


def _m(ticks: int) -> float:
    return round(int(ticks) * TICK_M, 2)


def _partition(rng: np.random.Generator, length: int, pieces: int, min_piece: int) -> list[int]:
    """Cut points splitting [0, length] into `pieces` parts each at least `min_piece` long."""
    spare = length - pieces * min_piece
    shares = rng.dirichlet(np.full(pieces, 2.0)) * spare
    sizes = [min_piece + int(s) for s in shares]
    sizes[-1] = length - sum(sizes[:-1])
    return list(np.cumsum(sizes)[:-1])


def _pieces_for(rng: np.random.Generator, length: int, min_piece: int, typical_range_m: tuple[float, float]) -> int:
    most = max(1, length // min_piece)
    wanted = int(round(length * TICK_M / rng.uniform(*typical_range_m)))
    return int(np.clip(wanted, 1, most))


def _hallway_layout(rng: np.random.Generator, long_t: int, short_t: int, p: GeneratorParams
                    ) -> tuple[list[_Rect], int] | None:
    """A corridor along the long axis with rooms on both sides, optionally big rooms at one end."""
    min_side = _ticks(p.min_room_side_m)
    hall_w = _ticks(rng.uniform(*p.hallway_width_range_m))
    band_room = short_t - hall_w
    if band_room < 2 * min_side:
        return None
    hall_y0 = int(np.clip(_ticks(rng.uniform(0.35, 0.65) * band_room * TICK_M), min_side, band_room - min_side))
    hall_y1 = hall_y0 + hall_w
    end_len = 0
    if rng.random() < 0.6:
        end_len = _ticks(rng.uniform(3.5, 5.5))
        if long_t - end_len < min_side:
            end_len = 0
    end_at_low_x = rng.random() < 0.5
    mid_x0, mid_x1 = (end_len, long_t) if end_at_low_x else (0, long_t - end_len)
    rects = [_Rect(mid_x0, hall_y0, mid_x1, hall_y1)]
    for band_y0, band_y1 in ((0, hall_y0), (hall_y1, short_t)):
        length = mid_x1 - mid_x0
        cuts = _partition(rng, length, _pieces_for(rng, length, min_side, (3.0, 4.5)), min_side)
        xs = [mid_x0, *[mid_x0 + c for c in cuts], mid_x1]
        rects += [_Rect(a, band_y0, b, band_y1) for a, b in zip(xs[:-1], xs[1:])]
    if end_len:
        ex0, ex1 = (0, end_len) if end_at_low_x else (long_t - end_len, long_t)
        if rng.random() < 0.6:
            split_y = hall_y0 if rng.random() < 0.5 else hall_y1
            rects += [_Rect(ex0, 0, ex1, split_y), _Rect(ex0, split_y, ex1, short_t)]
        else:
            rects.append(_Rect(ex0, 0, ex1, short_t))
    return rects, 0


def _guillotine_layout(rng: np.random.Generator, long_t: int, short_t: int, p: GeneratorParams
                       ) -> tuple[list[_Rect], int] | None:
    """Recursive splits of the footprint, larger rooms split first, cuts kept min_room_side apart."""
    min_side = _ticks(p.min_room_side_m)
    area_m2 = long_t * short_t * TICK_M ** 2
    lo, hi = p.room_count_range
    target = int(np.clip(round(area_m2 / rng.uniform(*p.room_area_per_room_range_m2)), lo, hi))
    rects = [_Rect(0, 0, long_t, short_t)]
    while len(rects) < target:
        splittable = [i for i, r in enumerate(rects) if max(r.w, r.h) >= 2 * min_side]
        if not splittable:
            return None
        areas = np.array([rects[i].area for i in splittable], dtype=np.float64)
        rect = rects.pop(splittable[int(rng.choice(len(splittable), p=areas / areas.sum()))])
        can_x, can_y = rect.w >= 2 * min_side, rect.h >= 2 * min_side
        # Mostly cut across the longer side, so rooms stay compact rather than corridor-like.
        longer_is_x = rect.w >= rect.h
        cut_x = can_x and (not can_y or (rng.random() < p.cut_longer_side_probability) == longer_is_x)
        length = rect.w if cut_x else rect.h
        cut = int(np.clip(round(rng.uniform(0.3, 0.7) * length), min_side, length - min_side))
        if cut_x:
            rects += [_Rect(rect.x0, rect.y0, rect.x0 + cut, rect.y1), _Rect(rect.x0 + cut, rect.y0, rect.x1, rect.y1)]
        else:
            rects += [_Rect(rect.x0, rect.y0, rect.x1, rect.y0 + cut), _Rect(rect.x0, rect.y0 + cut, rect.x1, rect.y1)]
    return rects, -1


def _layout(rng: np.random.Generator, p: GeneratorParams) -> tuple[list[_Rect], int] | None:
    """Room rectangles (sorted south to north, west to east) and the hallway's index (-1 if none)."""
    long_t = _ticks(rng.uniform(*p.footprint_long_range_m))
    short_t = _ticks(rng.uniform(*p.footprint_short_range_m))
    long_t, short_t = max(long_t, short_t), min(long_t, short_t)
    use_hallway = rng.random() < p.hallway_probability
    made = (_hallway_layout if use_hallway else _guillotine_layout)(rng, long_t, short_t, p)
    if made is None:
        return None
    rects, hallway = made
    lo, hi = p.room_count_range
    if not lo <= len(rects) <= hi:
        return None
    if rng.random() < 0.5:  # the long axis runs north-south
        rects = [r.transposed() for r in rects]
    hall_rect = rects[hallway] if hallway >= 0 else None
    rects = sorted(rects, key=lambda r: (r.y0, r.x0))
    return rects, (rects.index(hall_rect) if hall_rect is not None else -1)


def _assign_room_types(rng: np.random.Generator, rects: list[_Rect], hallway: int, p: GeneratorParams
                       ) -> list[str]:
    """Required types plus sampled extras, matched to rooms by size rank (with noise).

    Rooms are ranked by area discounted for narrowness, so a long thin room does not become the
    living or dining room.
    """
    indices = [i for i in range(len(rects)) if i != hallway]
    types = list(REQUIRED_ROOM_TYPES)
    taken = {t: 0 for t in EXTRA_ROOM_TYPES}
    for _ in range(len(indices) - len(types)):
        options = [t for t, (_, cap) in EXTRA_ROOM_TYPES.items() if taken[t] < cap]
        weights = np.array([EXTRA_ROOM_TYPES[t][0] for t in options])
        choice = options[int(rng.choice(len(options), p=weights / weights.sum()))]
        taken[choice] += 1
        types.append(choice)
    scores = np.array([ROOM_SIZE_RANK[t] for t in types]) + rng.normal(0.0, ROOM_SIZE_RANK_NOISE, len(types))
    types_by_score = [types[k] for k in np.argsort(-scores, kind="stable")]
    narrow_t = _ticks(p.narrow_room_side_m)

    def usable_area(i: int) -> float:
        return rects[i].area * min(1.0, min(rects[i].w, rects[i].h) / narrow_t)

    rooms_by_area = sorted(indices, key=lambda i: -usable_area(i))
    assigned = ["hallway"] * len(rects)
    for i, room_type in zip(rooms_by_area, types_by_score):
        assigned[i] = room_type
    return assigned


# ----------------------------------------------------------------------------------------------------
# Doors


@dataclass(frozen=True)
class _SharedWall:
    """Wall piece shared by two rooms: vertical (x fixed) or horizontal (y fixed), in ticks."""

    vertical: bool
    fixed: int
    lo: int
    hi: int


def _shared_wall(a: _Rect, b: _Rect) -> _SharedWall | None:
    if a.x1 == b.x0 or b.x1 == a.x0:
        lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
        if hi > lo:
            return _SharedWall(True, a.x1 if a.x1 == b.x0 else a.x0, lo, hi)
    if a.y1 == b.y0 or b.y1 == a.y0:
        lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
        if hi > lo:
            return _SharedWall(False, a.y1 if a.y1 == b.y0 else a.y0, lo, hi)
    return None


def _door_walls(rects: list[_Rect], p: GeneratorParams) -> dict[tuple[int, int], _SharedWall]:
    """Shared walls long enough for a door with its corner clearances, keyed by room index pair."""
    need = _ticks(p.door_width_range_m[0] + 2 * p.door_corner_clearance_m)
    walls = {}
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            wall = _shared_wall(rects[i], rects[j])
            if wall is not None and wall.hi - wall.lo >= need:
                walls[(i, j)] = wall
    return walls


def _door_cost(type_a: str, type_b: str) -> float:
    return (DOOR_PASS_COST.get(type_a, 2.0) + DOOR_PASS_COST.get(type_b, 2.0)
            + DOOR_PAIR_PENALTY.get(frozenset({type_a, type_b}), 0.0))


def _spanning_tree(n: int, costs: dict[tuple[int, int], float]) -> tuple[list[tuple[int, int]], float,
                                                                           list[tuple[int, int]]]:
    """Kruskal: (tree edges, total cost, unused edges); the tree is short of n - 1 edges if disconnected."""
    parent = list(range(n))

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    tree, spare, total = [], [], 0.0
    for (i, j), cost in sorted(costs.items(), key=lambda item: item[1]):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[ri] = rj
            tree.append((i, j))
            total += cost
        else:
            spare.append((i, j))
    return tree, total, spare


def _arrange_room_types(rng: np.random.Generator, rects: list[_Rect], types: list[str],
                        walls: dict[tuple[int, int], _SharedWall], p: GeneratorParams) -> list[str]:
    """Swap the types of similar-sized rooms while that makes the floor plan cheaper to walk.

    The cost is the spanning tree of door costs: a kitchen next to the living room, bathrooms and
    bedrooms off a hallway rather than on the way to other rooms.
    """
    types = list(types)
    movable = [k for k, t in enumerate(types) if t not in ("hallway", "living room")]
    if len(movable) < 2:
        return types

    def cost(candidate: list[str]) -> float:
        return _spanning_tree(len(rects), {e: _door_cost(candidate[e[0]], candidate[e[1]]) for e in walls})[1]

    best = cost(types)
    for _ in range(p.type_swap_proposals):
        i, j = rng.choice(movable, size=2, replace=False)
        ratio = rects[i].area / rects[j].area
        if types[i] == types[j] or not 1 / p.type_swap_area_ratio <= ratio <= p.type_swap_area_ratio:
            continue
        swapped = list(types)
        swapped[i], swapped[j] = swapped[j], swapped[i]
        new_cost = cost(swapped)
        if new_cost < best - 1e-9:
            types, best = swapped, new_cost
    return types


def _door_edges(rng: np.random.Generator, rects: list[_Rect], types: list[str],
                walls: dict[tuple[int, int], _SharedWall], p: GeneratorParams
                ) -> list[tuple[int, int, _SharedWall]] | None:
    """Cheapest spanning tree of (noisy) door costs, plus sometimes one extra door between open rooms."""
    costs = {e: _door_cost(types[e[0]], types[e[1]]) + rng.uniform(0.0, DOOR_COST_NOISE) for e in walls}
    tree, _, spare = _spanning_tree(len(rects), costs)
    if len(tree) != len(rects) - 1:
        return None
    spare = [e for e in spare if types[e[0]] in EXTRA_DOOR_ROOM_TYPES and types[e[1]] in EXTRA_DOOR_ROOM_TYPES]
    if spare and rng.random() < p.extra_door_probability:
        tree.append(spare[int(rng.integers(len(spare)))])
    return [(i, j, walls[(i, j)]) for i, j in tree]


def _door_segment(rng: np.random.Generator, wall: _SharedWall, p: GeneratorParams
                  ) -> tuple[tuple[float, float], tuple[float, float]]:
    clear = _ticks(p.door_corner_clearance_m)
    widest = min(_ticks(p.door_width_range_m[1]), wall.hi - wall.lo - 2 * clear)
    width = int(rng.integers(_ticks(p.door_width_range_m[0]), widest + 1))
    start = int(rng.integers(wall.lo + clear, wall.hi - clear - width + 1))
    a, b = _m(start), _m(start + width)
    fixed = _m(wall.fixed)
    return ((fixed, a), (fixed, b)) if wall.vertical else ((a, fixed), (b, fixed))


# ----------------------------------------------------------------------------------------------------
# Furniture

Box = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax in metres


def _boxes_overlap(a: Box, b: Box, margin_m: float = 0.0) -> bool:
    eps = 1e-9
    return (a[0] < b[2] + margin_m - eps and b[0] < a[2] + margin_m - eps
            and a[1] < b[3] + margin_m - eps and b[1] < a[3] + margin_m - eps)


def _grow(box: Box, by_m: float) -> Box:
    return (box[0] - by_m, box[1] - by_m, box[2] + by_m, box[3] + by_m)


def _union(boxes: list[Box]) -> Box:
    arr = np.array(boxes)
    return (float(arr[:, 0].min()), float(arr[:, 1].min()), float(arr[:, 2].max()), float(arr[:, 3].max()))


@dataclass
class _Placed:
    category: str
    center: tuple[float, float]
    width_m: float
    depth_m: float
    height_m: float
    yaw: float
    box: Box
    side: int | None = None  # wall side index if against a wall
    along_m: float = 0.0     # position along that wall


@dataclass
class _Candidate:
    center: tuple[float, float]
    width_m: float
    depth_m: float
    yaw: float
    side: int | None
    along_m: float
    height_m: float = 0.0

    def box(self) -> Box:
        along_x = abs(math.cos(self.yaw)) > 0.5
        hx, hy = (self.width_m / 2, self.depth_m / 2) if along_x else (self.depth_m / 2, self.width_m / 2)
        return (self.center[0] - hx, self.center[1] - hy, self.center[0] + hx, self.center[1] + hy)


@dataclass
class _RoomFurnisher:
    """Places one room's furniture; all state lives here for the duration of one room."""

    rect: Box
    door_zones: list[Box]
    approach_points: list[tuple[float, float]]
    params: GeneratorParams
    rng: np.random.Generator
    placed: list[_Placed] = field(default_factory=list)
    keep_out: list[Box] = field(default_factory=list)

    def __post_init__(self) -> None:
        x0, y0, x1, y1 = self.rect
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        # The clear central area: a fraction of each side, but leaving furniture-deep bands at the walls.
        half = [float(np.clip(min(self.params.center_clear_fraction * side / 2,
                                  side / 2 - self.params.center_clear_wall_band_m), 0.2, side / 2))
                for side in (x1 - x0, y1 - y0)]
        self.center_zone = (cx - half[0], cy - half[1], cx + half[0], cy + half[1])
        # Per-room raster (5 cm) for the robot-clearance check.
        self.xs = np.arange(x0 + TICK_M / 2, x1, TICK_M)
        self.ys = np.arange(y0 + TICK_M / 2, y1, TICK_M)
        inflate = self.params.robot_radius_m + self.params.inflation_slack_m
        self.inflate_m = inflate
        free_x = (self.xs - x0 >= inflate) & (x1 - self.xs >= inflate)
        free_y = (self.ys - y0 >= inflate) & (y1 - self.ys >= inflate)
        self.base_free = free_y[:, None] & free_x[None, :]
        self.approach_cells = [self._cell(px, py) for px, py in self.approach_points]

    # -- geometry of the walls -------------------------------------------------------------------
    def wall(self, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        """(origin, along, inward normal, length, yaw) of wall side 0=S, 1=E, 2=N, 3=W (CCW order)."""
        x0, y0, x1, y1 = self.rect
        if side == 0:
            return np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0, 0.0
        if side == 1:
            return np.array([x1, y0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), y1 - y0, math.pi / 2
        if side == 2:
            return np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0, math.pi
        return np.array([x0, y1]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), y1 - y0, -math.pi / 2

    def on_wall(self, side: int, along_m: float, width_m: float, depth_m: float, height_m: float) -> _Candidate:
        origin, along, normal, _, yaw = self.wall(side)
        c = origin + along * along_m + normal * (self.params.wall_gap_m + depth_m / 2)
        return _Candidate((float(c[0]), float(c[1])), width_m, depth_m, yaw, side, along_m, height_m)

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        row = int(np.clip((y - self.rect[1]) // TICK_M, 0, len(self.ys) - 1))
        col = int(np.clip((x - self.rect[0]) // TICK_M, 0, len(self.xs) - 1))
        return row, col

    def _index_range(self, coords: np.ndarray, lo: float, hi: float) -> slice:
        return slice(int(np.searchsorted(coords, lo, side="left")), int(np.searchsorted(coords, hi, side="right")))

    # -- checks ----------------------------------------------------------------------------------
    def navigable(self, boxes: list[Box]) -> bool:
        """Door approaches share one robot-sized free region that comes within reach of every box."""
        free = self.base_free.copy()
        for b in boxes:
            g = _grow(b, self.inflate_m)
            free[self._index_range(self.ys, g[1], g[3]), self._index_range(self.xs, g[0], g[2])] = False
        labels, _ = ndimage.label(free)
        ids = {int(labels[c]) for c in self.approach_cells}
        if len(ids) != 1 or 0 in ids:
            return False
        region = labels == ids.pop()
        reach = self.inflate_m + self.params.object_reach_m
        for b in boxes:
            g = _grow(b, reach)
            rows, cols = self._index_range(self.ys, g[1], g[3]), self._index_range(self.xs, g[0], g[2])
            dx = np.maximum(np.maximum(b[0] - self.xs[cols], self.xs[cols] - b[2]), 0.0)
            dy = np.maximum(np.maximum(b[1] - self.ys[rows], self.ys[rows] - b[3]), 0.0)
            near = np.hypot(dy[:, None], dx[None, :]) <= reach  # Euclidean, not the square window
            if not (region[rows, cols] & near).any():
                return False
        return True

    def fits(self, boxes: list[Box], keep_center_clear: bool) -> bool:
        """Clear of walls, objects and zones, and the room stays navigable with the boxes added."""
        return self.clear(boxes, keep_center_clear) and self.navigable([q.box for q in self.placed] + boxes)

    def clear(self, boxes: list[Box], keep_center_clear: bool) -> bool:
        """The cheap checks: inside the room, 0.1 m from other objects, off door zones and kept areas."""
        x0, y0, x1, y1 = self.rect
        gap = self.params.wall_gap_m - 1e-6
        for b in boxes:
            if b[0] < x0 + gap or b[1] < y0 + gap or b[2] > x1 - gap or b[3] > y1 - gap:
                return False
            if any(_boxes_overlap(b, q.box, self.params.object_gap_m) for q in self.placed):
                return False
            if any(_boxes_overlap(b, z) for z in self.door_zones):
                return False
            if keep_center_clear and _boxes_overlap(b, self.center_zone):
                return False
            if any(_boxes_overlap(b, z) for z in self.keep_out):
                return False
        return True

    # -- candidates ------------------------------------------------------------------------------
    def _size(self, rule: FurnitureRule) -> tuple[float, float, float]:
        w, d, h = rule.sizes[int(self.rng.integers(len(rule.sizes)))]
        j = self.params.size_jitter_fraction
        scale = self.rng.uniform(1 - j, 1 + j, 3)
        return round(float(w * scale[0]), 2), round(float(d * scale[1]), 2), round(float(h * scale[2]), 2)

    def _random_side(self, min_length_m: float, exclude: int | None = None) -> int | None:
        lengths = np.array([self.wall(s)[3] for s in range(4)])
        ok = lengths >= min_length_m + 2 * self.params.wall_gap_m
        if exclude is not None:
            ok[exclude] = False
        if not ok.any():
            return None
        weights = np.where(ok, lengths, 0.0)
        return int(self.rng.choice(4, p=weights / weights.sum()))

    def _anchor(self, category: str | None) -> _Placed | None:
        matches = [q for q in self.placed if q.category == category]
        return matches[int(self.rng.integers(len(matches)))] if matches else None

    def candidate(self, rule: FurnitureRule, attempt: int) -> _Candidate | None:
        w, d, h = self._size(rule)
        if rule.sideways_ok and self.rng.random() < (0.25 if attempt < self.params.placement_attempts // 2 else 0.6):
            w, d = d, w
        gap = self.params.wall_gap_m
        placement = rule.placement
        anchor = self._anchor(rule.anchor) if rule.anchor else None
        if rule.anchor and (anchor is None or anchor.side is None):
            if rule.placement == "beside":
                return None
            placement = "wall"  # opposite/front of something that is not against a wall
        if placement == "beside":
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            along = anchor.along_m + sign * (anchor.width_m / 2 + rule.gap_m + w / 2)
            return self.on_wall(anchor.side, along, w, d, h)
        if placement == "front":
            _, _, normal, _, yaw = self.wall(anchor.side)
            c = np.array(anchor.center) + normal * (anchor.depth_m / 2 + rule.gap_m + d / 2)
            return _Candidate((float(c[0]), float(c[1])), w, d, yaw + math.pi, None, 0.0, h)
        if placement == "opposite" and attempt < self.params.placement_attempts // 2:
            side = (anchor.side + 2) % 4
            length = self.wall(side)[3]
            along = length - anchor.along_m + self.rng.uniform(-0.3, 0.3)
            return self.on_wall(side, along, w, d, h)
        # "opposite" falls back to any other wall (a tv beside the couch it faces would be odd).
        side = self._random_side(w, exclude=anchor.side if placement == "opposite" else None)
        if side is None:
            return None
        length = self.wall(side)[3]
        lo, hi = gap + w / 2, length - gap - w / 2
        if placement == "corner":
            along = lo if self.rng.random() < 0.5 else hi
        else:
            along = self.rng.uniform(lo, hi)
        return self.on_wall(side, along, w, d, h)

    # -- placing ---------------------------------------------------------------------------------
    def _commit(self, category: str, cand: _Candidate) -> None:
        yaw = wrap_angle(cand.yaw)
        if abs(yaw + math.pi) < 1e-9:
            yaw = math.pi  # keep the readable +pi rather than -pi
        center = (round(float(cand.center[0]), 3), round(float(cand.center[1]), 3))
        snapped = _Candidate(center, cand.width_m, cand.depth_m, yaw, cand.side, cand.along_m)
        self.placed.append(_Placed(category, center, cand.width_m, cand.depth_m, cand.height_m, yaw,
                                   snapped.box(), cand.side, cand.along_m))

    def scan_candidates(self, rule: FurnitureRule) -> list[_Candidate]:
        """Every wall position (10 cm steps), variant and orientation, in random order.

        Random draws miss narrow feasible windows (a bed between two door zones); required pieces
        fall back to this exhaustive list.
        """
        step = self.params.scan_step_m
        gap = self.params.wall_gap_m
        found: list[_Candidate] = []
        anchors = [q for q in self.placed if q.category == rule.anchor and q.side is not None]
        for w, d, h in rule.sizes:
            for ww, dd in ((w, d), (d, w)) if rule.sideways_ok else ((w, d),):
                if rule.placement == "beside":
                    for q in anchors:
                        for sign in (1.0, -1.0):
                            along = q.along_m + sign * (q.width_m / 2 + rule.gap_m + ww / 2)
                            found.append(self.on_wall(q.side, along, ww, dd, h))
                    continue
                if rule.placement == "front":
                    for q in anchors:
                        _, _, normal, _, yaw = self.wall(q.side)
                        c = np.array(q.center) + normal * (q.depth_m / 2 + rule.gap_m + dd / 2)
                        found.append(_Candidate((float(c[0]), float(c[1])), ww, dd, yaw + math.pi, None, 0.0, h))
                    continue
                for side in range(4):
                    length = self.wall(side)[3]
                    lo, hi = gap + ww / 2, length - gap - ww / 2
                    if hi < lo:
                        continue
                    alongs = [lo, hi] if rule.placement == "corner" else np.arange(lo, hi + 1e-9, step)
                    found += [self.on_wall(side, float(t), ww, dd, h) for t in alongs]
        order = self.rng.permutation(len(found))
        return [found[k] for k in order]

    def place(self, rule: FurnitureRule) -> bool:
        if rule.placement == "table":
            return self.place_table(rule)
        for attempt in range(self.params.placement_attempts):
            cand = self.candidate(rule, attempt)
            if cand is None:
                continue
            if self.fits([cand.box()], rule.keep_center_clear):
                self._commit(rule.category, cand)
                return True
        if rule.probability < 1.0:
            return False
        for cand in self.scan_candidates(rule):
            if self.fits([cand.box()], rule.keep_center_clear):
                self._commit(rule.category, cand)
                return True
        return False

    def _chair_slots(self, table: _Candidate) -> list[_Candidate]:
        """Chairs facing the table: along both long sides first, then at the ends."""
        cw, cd, ch = CHAIR_SIZE
        tb = table.box()
        tcx, tcy = table.center
        gap = self.params.object_gap_m + 0.02
        long_x = (tb[2] - tb[0]) >= (tb[3] - tb[1])
        length = max(tb[2] - tb[0], tb[3] - tb[1])
        per_side = 2 if length >= 1.35 else 1
        offsets = [-length / 4, length / 4] if per_side == 2 else [0.0]
        slots = []
        for off in offsets:
            if long_x:
                slots.append(_Candidate((tcx + off, tb[1] - gap - cd / 2), cw, cd, 0.0, None, 0.0, ch))
                slots.append(_Candidate((tcx - off, tb[3] + gap + cd / 2), cw, cd, math.pi, None, 0.0, ch))
            else:
                slots.append(_Candidate((tb[2] + gap + cd / 2, tcy + off), cw, cd, math.pi / 2, None, 0.0, ch))
                slots.append(_Candidate((tb[0] - gap - cd / 2, tcy - off), cw, cd, -math.pi / 2, None, 0.0, ch))
        if long_x:
            slots.append(_Candidate((tb[0] - gap - cd / 2, tcy), cw, cd, -math.pi / 2, None, 0.0, ch))
            slots.append(_Candidate((tb[2] + gap + cd / 2, tcy), cw, cd, math.pi / 2, None, 0.0, ch))
        else:
            slots.append(_Candidate((tcx, tb[1] - gap - cd / 2), cw, cd, 0.0, None, 0.0, ch))
            slots.append(_Candidate((tcx, tb[3] + gap + cd / 2), cw, cd, math.pi, None, 0.0, ch))
        return slots

    def place_table(self, rule: FurnitureRule) -> bool:
        """Table with chairs in the centre and a free corridor around them, else against a wall.

        Tries the larger tables and more chairs first; the centre is drawn from the range where the
        group and its corridor fit inside the room.
        """
        x0, y0, x1, y1 = self.rect
        chairs_wanted = int(self.rng.integers(rule.chairs[0], rule.chairs[1] + 1))
        corridor = self.params.table_corridor_m
        long_yaw = 0.0 if (x1 - x0) >= (y1 - y0) else math.pi / 2
        tries_per_layout = 4
        for n_chairs in range(chairs_wanted, 1, -1):
            for w, d, h in rule.sizes:
                for yaw in (long_yaw, long_yaw + math.pi / 2 - 2 * long_yaw):
                    probe = _Candidate((0.0, 0.0), w, d, yaw, None, 0.0, h)
                    chairs = self._chair_slots(probe)[:n_chairs]
                    group = _union([probe.box()] + [c.box() for c in chairs])
                    lo_x, hi_x = x0 + corridor - group[0], x1 - corridor - group[2]
                    lo_y, hi_y = y0 + corridor - group[1], y1 - corridor - group[3]
                    if lo_x > hi_x or lo_y > hi_y:
                        continue
                    for _ in range(tries_per_layout):
                        cx, cy = self.rng.uniform(lo_x, hi_x), self.rng.uniform(lo_y, hi_y)
                        table = _Candidate((cx, cy), w, d, yaw, None, 0.0, h)
                        placed_chairs = self._chair_slots(table)[:n_chairs]
                        boxes = [table.box()] + [c.box() for c in placed_chairs]
                        moved = (group[0] + cx, group[1] + cy, group[2] + cx, group[3] + cy)
                        if any(_boxes_overlap(_grow(moved, corridor), q.box) for q in self.placed):
                            continue
                        if self.fits(boxes, keep_center_clear=False):
                            self._commit(rule.category, table)
                            for c in placed_chairs:
                                self._commit("chair", c)
                            self.keep_out.append(_grow(moved, corridor))
                            return True
        return self._place_table_at_wall(rule, chairs_wanted)

    def _place_table_at_wall(self, rule: FurnitureRule, chairs_wanted: int) -> bool:
        """Fallback for rooms too small for a free-standing table: against a wall, at the spot where
        the most chairs fit (a table with one chair hardly says 'dining')."""
        options = []
        for w, d, h in rule.sizes[-2:]:
            for side in range(4):
                length = self.wall(side)[3]
                lo, hi = self.params.wall_gap_m + w / 2, length - self.params.wall_gap_m - w / 2
                for along in np.arange(lo, hi + 1e-9, self.params.scan_step_m):
                    table = self.on_wall(side, float(along), w, d, h)
                    if not self.clear([table.box()], keep_center_clear=False):
                        continue
                    chairs = [c for c in self._chair_slots(table) if self.clear([c.box()], keep_center_clear=False)]
                    options.append((min(len(chairs), chairs_wanted), self.rng.random(), table, chairs))
        options.sort(key=lambda o: (-o[0], o[1]))
        for _, _, table, chairs in options[: self.params.placement_attempts]:
            if not self.fits([table.box()], keep_center_clear=False):
                continue
            self._commit(rule.category, table)
            placed_chairs = 0
            for chair in chairs:
                if placed_chairs < chairs_wanted and self.fits([chair.box()], keep_center_clear=False):
                    self._commit("chair", chair)
                    placed_chairs += 1
            return True
        return False

    def furnish(self, recipe: tuple[FurnitureRule, ...]) -> int:
        """Apply a recipe; if a required piece did not fit, refurnish the room (a few times, keep the best).

        A required piece can fail because of where an earlier one went (the office chair in front
        of a desk facing a door), so the whole room is redone rather than the piece alone.
        """
        best: tuple[int, list[_Placed], list[Box]] | None = None
        for _ in range(self.params.furnish_attempts):
            self.placed, self.keep_out = [], []
            missing = self._furnish_once(recipe)
            if best is None or missing < best[0]:
                best = (missing, self.placed, self.keep_out)
            if missing == 0:
                break
        self.placed, self.keep_out = best[1], best[2]
        return best[0]

    def _furnish_once(self, recipe: tuple[FurnitureRule, ...]) -> int:
        """Apply a room recipe in order (required pieces first, so they get the best wall spots);
        returns how many required pieces could not be placed."""
        missing = 0
        alternatives: dict[str, list[FurnitureRule]] = {}
        for rule in recipe:
            if rule.one_of:
                alternatives.setdefault(rule.one_of, []).append(rule)
        chosen = {}
        for key, rules in alternatives.items():
            weights = np.array([r.probability for r in rules])
            chosen[key] = rules[int(self.rng.choice(len(rules), p=weights / weights.sum()))]
        for rule in recipe:
            if rule.one_of:
                if chosen[rule.one_of] is not rule:
                    continue
            elif self.rng.random() >= rule.probability:
                continue
            count = int(self.rng.integers(rule.count[0], rule.count[1] + 1))
            for _ in range(count):
                if not self.place(rule):
                    missing += rule.probability >= 1.0 and rule.one_of is None
                    break
        return missing


def _door_zones_and_approaches(rect: Box, doors: list[Door], p: GeneratorParams
                               ) -> tuple[list[Box], list[tuple[float, float]]]:
    """Clear zones (door span x 1.2 m each side) and the points 0.5 m inside the room at each door."""
    zones, points = [], []
    cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
    depth, side = p.door_clear_depth_m, p.door_clear_side_margin_m
    for door in doors:
        (ax, ay), (bx, by) = door.segment
        mx, my = (ax + bx) / 2, (ay + by) / 2
        if ax == bx:  # vertical wall
            zones.append((ax - depth, min(ay, by) - side, ax + depth, max(ay, by) + side))
            points.append((mx + math.copysign(p.door_approach_m, cx - mx), my))
        else:
            zones.append((min(ax, bx) - side, ay - depth, max(ax, bx) + side, ay + depth))
            points.append((mx, my + math.copysign(p.door_approach_m, cy - my)))
    return zones, points


# ----------------------------------------------------------------------------------------------------
# Assembly


def _room_polygon(rect: _Rect, all_rects: list[_Rect]) -> tuple[tuple[float, float], ...]:
    """Counter-clockwise rectangle with the T-junction vertices of neighbouring walls inserted."""
    corners = {(r.x0, r.y0) for r in all_rects} | {(r.x1, r.y0) for r in all_rects} | {
        (r.x1, r.y1) for r in all_rects} | {(r.x0, r.y1) for r in all_rects}
    south = sorted(x for x, y in corners if y == rect.y0 and rect.x0 < x < rect.x1)
    east = sorted(y for x, y in corners if x == rect.x1 and rect.y0 < y < rect.y1)
    north = sorted((x for x, y in corners if y == rect.y1 and rect.x0 < x < rect.x1), reverse=True)
    west = sorted((y for x, y in corners if x == rect.x0 and rect.y0 < y < rect.y1), reverse=True)
    ticks = ([(rect.x0, rect.y0)] + [(x, rect.y0) for x in south] + [(rect.x1, rect.y0)]
             + [(rect.x1, y) for y in east] + [(rect.x1, rect.y1)] + [(x, rect.y1) for x in north]
             + [(rect.x0, rect.y1)] + [(rect.x0, y) for y in west])
    return tuple((_m(x), _m(y)) for x, y in ticks)


def _try_house(rng: np.random.Generator, name: str, p: GeneratorParams) -> House | None:
    layout = _layout(rng, p)
    if layout is None:
        return None
    rects, hallway = layout
    walls = _door_walls(rects, p)
    types = _arrange_room_types(rng, rects, _assign_room_types(rng, rects, hallway, p), walls, p)
    edges = _door_edges(rng, rects, types, walls, p)
    if edges is None:
        return None
    ids = [f"r{k}" for k in range(len(rects))]
    rooms = tuple(Room(id=ids[k], type=types[k], polygon=_room_polygon(rects[k], rects)) for k in range(len(rects)))
    doors = tuple(Door(rooms=(ids[i], ids[j]), segment=_door_segment(rng, wall, p)) for i, j, wall in edges)
    objects: list[HouseObject] = []
    for k, rect in enumerate(rects):
        room_doors = [d for d in doors if ids[k] in d.rooms]
        zones, approaches = _door_zones_and_approaches(rect.metres(), room_doors, p)
        furnisher = _RoomFurnisher(rect.metres(), zones, approaches, p, rng)
        if furnisher.furnish(ROOM_RECIPES.get(types[k], ())):
            return None  # a room without its defining furniture (a bedroom with no bed) is not wanted
        for q in furnisher.placed:
            objects.append(HouseObject(id=f"o{len(objects)}", category=q.category, room=ids[k], center=q.center,
                                       size=(q.width_m, q.depth_m), yaw=q.yaw, height=q.height_m))
    house = House(name=name, rooms=rooms, doors=doors, objects=tuple(objects))
    validate_house(house)
    return house


def generate_house(seed: int, name: str | None = None, params: GeneratorParams | None = None) -> House:
    """A furnished house, the same for the same seed (numpy Generator), that passes validate_house."""
    p = params or GeneratorParams()
    rng = np.random.default_rng(seed)
    for _ in range(p.layout_attempts):
        house = _try_house(rng, name or f"gen-{seed}", p)
        if house is not None:
            return house
    raise HouseGenerationError(f"seed {seed}: no valid layout in {p.layout_attempts} attempts")
