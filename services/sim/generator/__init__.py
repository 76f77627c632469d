"""Procedural houses from a seed (docs/simulator.md, "Generated houses").

The project asks whether semantic cues from objects help a robot find a goal object (LFG, paper
sections 4-5), so a generated house must make its rooms recognisable from their contents: each room
type has its own furniture with realistic frequencies and sizes, and the ObjectNav goal categories
(chair, couch, potted plant, bed, toilet, tv) live mostly in their typical rooms.

Pipeline: a rectangular footprint is cut into rectangular rooms (a hallway layout or recursive
guillotine splits), room types are matched to room sizes, doors are put on shared walls along a
cheapest spanning tree of the adjacency graph (bathrooms and bedrooms prefer to be leaves), and
furniture is placed against walls by per-type recipes, keeping door approaches, a central area and
a robot-sized path to every door and object free (checked on a 5 cm raster per room).

Houses are 12-20 by 9-14 m with 6-12 rooms: large enough that the order of the frontiers matters
(runs/eval/FINDINGS.md, "Speed", says how smaller ones left guidance nothing to win).

Each stage has its module: the floor plan, rooms in 5 cm ticks and their doors (``floorplan.py``); the
room statistics and furniture recipes (``recipes.py``); furnishing one room (``furnish.py``, its pieces
as boxes in ``footprints.py``). This module holds the parameters and assembles the house.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from services.sim.generator.floorplan import (
    arrange_room_types,
    assign_room_types,
    door_edges,
    door_segment,
    door_walls,
    door_zones_and_approaches,
    room_layout,
    room_polygon,
)
from services.sim.generator.footprints import Placed
from services.sim.generator.furnish import RoomFurnisher
from services.sim.generator.recipes import (
    EXTRA_ROOM_TYPES,
    REQUIRED_ROOM_TYPES,
    ROOM_RECIPES,
    FurnitureRule,
)
from services.sim.house import Door, House, HouseObject, Room
from services.sim.house_checks import validate_house
from shared.geometry import ROBOT_RADIUS_M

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
    robot_radius_m: float = ROBOT_RADIUS_M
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
# Assembly


@dataclass(frozen=True)
class HouseStyle:
    """What sets a kind of house apart from the shared pipeline: its room types, each room's recipe, and the
    pieces a furnished room adds (rich.py's items on furniture). The procedural default draws nothing extra
    from the generator, so its houses stay what they were for every seed."""

    required_room_types: tuple[str, ...] = REQUIRED_ROOM_TYPES
    extra_room_types: dict[str, tuple[float, int]] = field(default_factory=lambda: EXTRA_ROOM_TYPES)
    # (rng, the rooms' types) -> each room's furniture rules
    recipes: Callable[[np.random.Generator, list[str]], list[tuple[FurnitureRule, ...]]] = \
        lambda rng, types: [ROOM_RECIPES.get(t, ()) for t in types]
    # (rng, a room's placed furniture, its type) -> more pieces (on top of it, say)
    extras: Callable[[np.random.Generator, list[Placed], str], list[Placed]] = lambda rng, placed, room_type: []


def _try_house(rng: np.random.Generator, name: str, p: GeneratorParams, style: HouseStyle) -> House | None:
    layout = room_layout(rng, p)
    if layout is None:
        return None
    rects, hallway = layout
    walls = door_walls(rects, p)
    assigned = assign_room_types(rng, rects, hallway, p, style.required_room_types, style.extra_room_types)
    types = arrange_room_types(rng, rects, assigned, walls, p)
    edges = door_edges(rng, rects, types, walls, p)
    if edges is None:
        return None
    ids = [f"r{k}" for k in range(len(rects))]
    rooms = tuple(Room(id=ids[k], type=types[k], polygon=room_polygon(rects[k], rects)) for k in range(len(rects)))
    doors = tuple(Door(rooms=(ids[i], ids[j]), segment=door_segment(rng, wall, p)) for i, j, wall in edges)
    recipes = style.recipes(rng, types)
    objects: list[HouseObject] = []
    for k, rect in enumerate(rects):
        room_doors = [d for d in doors if ids[k] in d.rooms]
        zones, approaches = door_zones_and_approaches(rect.metres(), room_doors, p)
        furnisher = RoomFurnisher(rect.metres(), zones, approaches, p, rng)
        if furnisher.furnish(recipes[k]):
            return None  # a room without its defining furniture (a bedroom with no bed) is not wanted
        for q in furnisher.placed + style.extras(rng, furnisher.placed, types[k]):
            objects.append(HouseObject(id=f"o{len(objects)}", category=q.category, room=ids[k], center=q.center,
                                       size=(q.width_m, q.depth_m), yaw=q.yaw, height=q.height_m))
    house = House(name=name, rooms=rooms, doors=doors, objects=tuple(objects))
    validate_house(house)
    return house


def generate_house(seed: int, name: str | None = None, params: GeneratorParams | None = None,
                   style: HouseStyle = HouseStyle()) -> House:
    """A furnished house, the same for the same seed (numpy Generator), that passes validate_house."""
    p = params or GeneratorParams()
    rng = np.random.default_rng(seed)
    for _ in range(p.layout_attempts):
        house = _try_house(rng, name or f"gen-{seed}", p, style)
        if house is not None:
            return house
    raise HouseGenerationError(f"seed {seed}: no valid layout in {p.layout_attempts} attempts")
