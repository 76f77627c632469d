"""Validation of the `lfg-house/1` model: every check a house or an episode list must pass, raising on
the first problem with a message that names it (the room, door, object or episode and what is wrong).

Loading a house or episodes file runs these checks (``services/sim/house.py``), so a world that reaches
the simulator is well formed; whether an episode's start is reachable needs the rasterised floor and is
checked elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from services.sim.polygons import (
    VERTEX_EPS_M,
    WALL_TOLERANCE_M,
    polygon_self_intersections,
    polygon_signed_area,
    segment_on_outline,
)

if TYPE_CHECKING:  # the model imports these checks, so its types are for annotations only
    from services.sim.house import Door, EpisodeSpec, House, HouseObject, Room

# Tolerances and limits of the format (docs/simulator.md, "House files (lfg-house/1)": a door segment lies
# on the wall the two rooms share and is about a metre long).
DOOR_MIN_LENGTH_M = 0.6
DOOR_MAX_LENGTH_M = 2.0
MIN_POLYGON_AREA_M2 = 1e-4


class HouseFormatError(ValueError):
    """A house file or dict does not follow `lfg-house/1`; the message names the first problem."""


class EpisodeFormatError(HouseFormatError):
    """An `H.episodes.json` list is malformed; the message names the episode and the problem."""


def _finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _lower_case_name(name: str) -> bool:
    return bool(name) and name == name.strip() and name == name.lower()


def _validate_room(room: Room) -> None:
    where = f"room '{room.id}'"
    if not _lower_case_name(room.type):
        raise HouseFormatError(f"{where}: type {room.type!r} must be a non-empty lower-case name")
    if any(len(pt) != 2 for pt in room.polygon):
        raise HouseFormatError(f"{where}: every polygon vertex must be [x, y]")
    if not _finite(c for pt in room.polygon for c in pt):
        raise HouseFormatError(f"{where}: polygon has a non-finite coordinate")
    verts = room.vertices()
    n = len(verts)
    if n >= 2:
        steps = np.hypot(*(np.roll(verts, -1, axis=0) - verts).T)
        if np.any(steps <= VERTEX_EPS_M):
            k = int(np.flatnonzero(steps <= VERTEX_EPS_M)[0])
            raise HouseFormatError(
                f"{where}: polygon repeats vertex {k} as vertex {(k + 1) % n} (list each vertex once)")
    distinct = {(round(x, 6), round(y, 6)) for x, y in verts.tolist()}
    if len(distinct) < 3:
        raise HouseFormatError(f"{where}: polygon needs at least 3 distinct vertices, has {len(distinct)}")
    # Self-intersection first: orientation and area mean nothing for a bow tie.
    crossings = polygon_self_intersections(verts)
    if crossings:
        i, j = crossings[0]
        raise HouseFormatError(f"{where}: polygon is self-intersecting (edges {i} and {j} meet)")
    area = polygon_signed_area(verts)
    if abs(area) < MIN_POLYGON_AREA_M2:
        raise HouseFormatError(f"{where}: polygon has zero area")
    if area < 0:
        raise HouseFormatError(f"{where}: polygon is clockwise (list vertices counter-clockwise)")


def _validate_door(index: int, door: Door, rooms: dict[str, Room], tolerance_m: float) -> None:
    where = f"door {index} ({'-'.join(map(str, door.rooms))})"
    if len(door.rooms) != 2:
        raise HouseFormatError(f"{where}: must name exactly two rooms")
    a, b = door.rooms
    for rid in (a, b):
        if rid not in rooms:
            raise HouseFormatError(f"{where}: unknown room '{rid}'")
    if a == b:
        raise HouseFormatError(f"{where}: joins room '{a}' to itself")
    if len(door.segment) != 2 or any(len(pt) != 2 for pt in door.segment):
        raise HouseFormatError(f"{where}: segment must be two points [[x, y], [x, y]]")
    if not _finite(c for pt in door.segment for c in pt):
        raise HouseFormatError(f"{where}: segment has a non-finite coordinate")
    width = door.width_m
    if not DOOR_MIN_LENGTH_M <= width <= DOOR_MAX_LENGTH_M:
        raise HouseFormatError(
            f"{where}: segment is {width:.2f} m long, expected {DOOR_MIN_LENGTH_M}-{DOOR_MAX_LENGTH_M} m")
    seg = np.asarray(door.segment, dtype=np.float64)
    for rid in (a, b):
        if not segment_on_outline(seg, rooms[rid].vertices(), tolerance_m):
            raise HouseFormatError(f"{where}: segment is not on a wall shared by '{a}' and '{b}' "
                                   f"(not on the outline of '{rid}')")


def _validate_object(obj: HouseObject, rooms: dict[str, Room]) -> None:
    where = f"object '{obj.id}'"
    if not _lower_case_name(obj.category):
        raise HouseFormatError(f"{where}: category {obj.category!r} must be a non-empty lower-case name")
    if obj.room not in rooms:
        raise HouseFormatError(f"{where}: unknown room '{obj.room}'")
    if len(obj.center) != 2 or len(obj.size) != 2:
        raise HouseFormatError(f"{where}: center and size must each have two numbers")
    if not _finite([*obj.center, *obj.size, obj.yaw, obj.height]):
        raise HouseFormatError(f"{where}: non-finite number in center, size, yaw or height")
    if min(obj.size) <= 0:
        raise HouseFormatError(f"{where}: size {list(obj.size)} must be positive")
    if obj.height <= 0:
        raise HouseFormatError(f"{where}: height {obj.height} must be positive")
    if not rooms[obj.room].contains(*obj.center):
        raise HouseFormatError(f"{where}: center {list(obj.center)} is outside its room '{obj.room}'")


def _validate_connectivity(house: House) -> None:
    neighbours: dict[str, set[str]] = {r.id: set() for r in house.rooms}
    for door in house.doors:
        a, b = door.rooms
        neighbours[a].add(b)
        neighbours[b].add(a)
    first = house.rooms[0].id
    seen = {first}
    todo = [first]
    while todo:
        for nxt in neighbours[todo.pop()] - seen:
            seen.add(nxt)
            todo.append(nxt)
    unreachable = [r.id for r in house.rooms if r.id not in seen]
    if unreachable:
        names = ", ".join(f"'{r}'" for r in unreachable)
        raise HouseFormatError(f"rooms not reachable through doors from room '{first}': {names}")


def validate_house(house: House, wall_tolerance_m: float = WALL_TOLERANCE_M) -> None:
    """Check a house against `lfg-house/1`; raise HouseFormatError on the first problem.

    Order: name, rooms (unique ids, simple counter-clockwise polygons), doors (known rooms, about a
    metre long, on a wall both rooms share), objects (unique ids, known room, centre inside it,
    positive size and height, lower-case category), then that the door graph connects all rooms.
    """
    if not isinstance(house.name, str) or not house.name:
        raise HouseFormatError("house: name must be a non-empty string")
    if not house.rooms:
        raise HouseFormatError("house: has no rooms")
    rooms: dict[str, Room] = {}
    for room in house.rooms:
        if not room.id:
            raise HouseFormatError("room with an empty id")
        if room.id in rooms:
            raise HouseFormatError(f"room '{room.id}': duplicate id")
        _validate_room(room)
        rooms[room.id] = room
    for index, door in enumerate(house.doors):
        _validate_door(index, door, rooms, wall_tolerance_m)
    object_ids: set[str] = set()
    for obj in house.objects:
        if not obj.id:
            raise HouseFormatError("object with an empty id")
        if obj.id in object_ids:
            raise HouseFormatError(f"object '{obj.id}': duplicate id")
        object_ids.add(obj.id)
        _validate_object(obj, rooms)
    _validate_connectivity(house)


def validate_episodes(episodes: Sequence[EpisodeSpec]) -> None:
    """Finite numbers, non-empty unique ids, lower-case goal categories; EpisodeFormatError otherwise."""
    seen: set[str] = set()
    for index, ep in enumerate(episodes):
        if not isinstance(ep.episode_id, str) or not ep.episode_id:
            raise EpisodeFormatError(f"episodes[{index}]: episode_id must be a non-empty string")
        where = f"episode '{ep.episode_id}'"
        if ep.episode_id in seen:
            raise EpisodeFormatError(f"{where}: duplicate episode_id")
        seen.add(ep.episode_id)
        if len(ep.start) != 2 or not _finite([*ep.start, ep.heading_rad]):
            raise EpisodeFormatError(f"{where}: start and heading_rad must be finite numbers")
        if not isinstance(ep.object_category, str) or not _lower_case_name(ep.object_category):
            raise EpisodeFormatError(f"{where}: object_category {ep.object_category!r} must be a non-empty "
                                     "lower-case name")
