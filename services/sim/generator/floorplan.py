"""The generator's floor plan: a rectangular footprint cut into rectangular rooms, room types matched to
room sizes, and doors on shared walls along a cheapest spanning tree of the adjacency graph.

Layout coordinates are integer ticks of 5 cm, so rooms that share a wall share its coordinates
exactly; room polygons also carry the T-junction vertices of neighbouring walls, so every shared
wall piece is an edge of both rooms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from services.sim.generator.footprints import Box
from services.sim.generator.recipes import (
    DOOR_COST_NOISE,
    DOOR_PAIR_PENALTY,
    DOOR_PASS_COST,
    EXTRA_DOOR_ROOM_TYPES,
    EXTRA_ROOM_TYPES,
    REQUIRED_ROOM_TYPES,
    ROOM_SIZE_RANK,
    ROOM_SIZE_RANK_NOISE,
)
from services.sim.house import Door

if TYPE_CHECKING:  # the generator imports this module; its parameters are for annotations only
    from services.sim.generator import GeneratorParams

TICK_M = 0.05


@dataclass(frozen=True)
class Rect:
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

    def transposed(self) -> "Rect":
        return Rect(self.y0, self.x0, self.y1, self.x1)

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
                    ) -> tuple[list[Rect], int] | None:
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
    rects = [Rect(mid_x0, hall_y0, mid_x1, hall_y1)]
    for band_y0, band_y1 in ((0, hall_y0), (hall_y1, short_t)):
        length = mid_x1 - mid_x0
        cuts = _partition(rng, length, _pieces_for(rng, length, min_side, (3.0, 4.5)), min_side)
        xs = [mid_x0, *[mid_x0 + c for c in cuts], mid_x1]
        rects += [Rect(a, band_y0, b, band_y1) for a, b in zip(xs[:-1], xs[1:])]
    if end_len:
        ex0, ex1 = (0, end_len) if end_at_low_x else (long_t - end_len, long_t)
        if rng.random() < 0.6:
            split_y = hall_y0 if rng.random() < 0.5 else hall_y1
            rects += [Rect(ex0, 0, ex1, split_y), Rect(ex0, split_y, ex1, short_t)]
        else:
            rects.append(Rect(ex0, 0, ex1, short_t))
    return rects, 0


def _guillotine_layout(rng: np.random.Generator, long_t: int, short_t: int, p: GeneratorParams
                       ) -> tuple[list[Rect], int] | None:
    """Recursive splits of the footprint, larger rooms split first, cuts kept min_room_side apart."""
    min_side = _ticks(p.min_room_side_m)
    area_m2 = long_t * short_t * TICK_M ** 2
    lo, hi = p.room_count_range
    target = int(np.clip(round(area_m2 / rng.uniform(*p.room_area_per_room_range_m2)), lo, hi))
    rects = [Rect(0, 0, long_t, short_t)]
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
            rects += [Rect(rect.x0, rect.y0, rect.x0 + cut, rect.y1), Rect(rect.x0 + cut, rect.y0, rect.x1, rect.y1)]
        else:
            rects += [Rect(rect.x0, rect.y0, rect.x1, rect.y0 + cut), Rect(rect.x0, rect.y0 + cut, rect.x1, rect.y1)]
    return rects, -1


def room_layout(rng: np.random.Generator, p: GeneratorParams) -> tuple[list[Rect], int] | None:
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


def assign_room_types(rng: np.random.Generator, rects: list[Rect], hallway: int, p: GeneratorParams,
                      required: tuple[str, ...] = REQUIRED_ROOM_TYPES,
                      extra: dict[str, tuple[float, int]] = EXTRA_ROOM_TYPES) -> list[str]:
    """Required types plus sampled extras, matched to rooms by size rank (with noise).

    Rooms are ranked by area discounted for narrowness, so a long thin room does not become the
    living or dining room. `required` and `extra` (weight, cap) default to the procedural houses' tables.
    """
    indices = [i for i in range(len(rects)) if i != hallway]
    types = list(required)
    taken = {t: 0 for t in extra}
    for _ in range(len(indices) - len(types)):
        options = [t for t, (_, cap) in extra.items() if taken[t] < cap]
        weights = np.array([extra[t][0] for t in options])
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
class SharedWall:
    """Wall piece shared by two rooms: vertical (x fixed) or horizontal (y fixed), in ticks."""

    vertical: bool
    fixed: int
    lo: int
    hi: int


def _shared_wall(a: Rect, b: Rect) -> SharedWall | None:
    if a.x1 == b.x0 or b.x1 == a.x0:
        lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
        if hi > lo:
            return SharedWall(True, a.x1 if a.x1 == b.x0 else a.x0, lo, hi)
    if a.y1 == b.y0 or b.y1 == a.y0:
        lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
        if hi > lo:
            return SharedWall(False, a.y1 if a.y1 == b.y0 else a.y0, lo, hi)
    return None


def door_walls(rects: list[Rect], p: GeneratorParams) -> dict[tuple[int, int], SharedWall]:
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


def arrange_room_types(rng: np.random.Generator, rects: list[Rect], types: list[str],
                        walls: dict[tuple[int, int], SharedWall], p: GeneratorParams) -> list[str]:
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


def door_edges(rng: np.random.Generator, rects: list[Rect], types: list[str],
                walls: dict[tuple[int, int], SharedWall], p: GeneratorParams
                ) -> list[tuple[int, int, SharedWall]] | None:
    """Cheapest spanning tree of (noisy) door costs, plus sometimes one extra door between open rooms."""
    costs = {e: _door_cost(types[e[0]], types[e[1]]) + rng.uniform(0.0, DOOR_COST_NOISE) for e in walls}
    tree, _, spare = _spanning_tree(len(rects), costs)
    if len(tree) != len(rects) - 1:
        return None
    spare = [e for e in spare if types[e[0]] in EXTRA_DOOR_ROOM_TYPES and types[e[1]] in EXTRA_DOOR_ROOM_TYPES]
    if spare and rng.random() < p.extra_door_probability:
        tree.append(spare[int(rng.integers(len(spare)))])
    return [(i, j, walls[(i, j)]) for i, j in tree]


def door_segment(rng: np.random.Generator, wall: SharedWall, p: GeneratorParams
                  ) -> tuple[tuple[float, float], tuple[float, float]]:
    clear = _ticks(p.door_corner_clearance_m)
    widest = min(_ticks(p.door_width_range_m[1]), wall.hi - wall.lo - 2 * clear)
    width = int(rng.integers(_ticks(p.door_width_range_m[0]), widest + 1))
    start = int(rng.integers(wall.lo + clear, wall.hi - clear - width + 1))
    a, b = _m(start), _m(start + width)
    fixed = _m(wall.fixed)
    return ((fixed, a), (fixed, b)) if wall.vertical else ((a, fixed), (b, fixed))


def door_zones_and_approaches(rect: Box, doors: list[Door], p: GeneratorParams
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


def room_polygon(rect: Rect, all_rects: list[Rect]) -> tuple[tuple[float, float], ...]:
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
