"""The `lfg-house/1` house model (DESIGN section 4): rooms, doors and objects in metres.

Polygons list each vertex once, counter-clockwise; yaw is radians counter-clockwise from +x and an
object's ``size[0]`` runs along its yaw. Walls follow room outlines except where a door opens them.

Every world (generated or converted) is written to and read from one JSON file so houses can be
inspected, shared and held out; loading validates everything and names the first problem it finds.
Episodes of a house file ``H.json`` live beside it in ``H.episodes.json``. Whether an episode's start
is reachable needs the rasterised floor and is checked elsewhere.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HOUSE_FORMAT = "lfg-house/1"

# Tolerances and limits of the format (DESIGN section 4: "a door segment lies on the wall the two rooms
# share and is about a metre long").
WALL_TOLERANCE_M = 0.02
DOOR_MIN_LENGTH_M = 0.6
DOOR_MAX_LENGTH_M = 2.0
MIN_POLYGON_AREA_M2 = 1e-4
VERTEX_EPS_M = 1e-6


class HouseFormatError(ValueError):
    """A house file or dict does not follow `lfg-house/1`; the message names the first problem."""


class EpisodeFormatError(HouseFormatError):
    """An `H.episodes.json` list is malformed; the message names the episode and the problem."""


@dataclass(frozen=True)
class Room:
    id: str
    type: str
    polygon: tuple[tuple[float, float], ...]

    def vertices(self) -> np.ndarray:
        """Polygon as an (n, 2) float array, counter-clockwise."""
        return np.asarray(self.polygon, dtype=np.float64).reshape(-1, 2)

    @property
    def area_m2(self) -> float:
        return polygon_signed_area(self.vertices())

    def centroid(self) -> tuple[float, float]:
        """Area centroid (inside the room for the convex rooms the generator makes)."""
        return polygon_centroid(self.vertices())

    def contains(self, x_m: float, y_m: float) -> bool:
        return bool(points_in_polygon(np.array([[x_m, y_m]]), self.vertices())[0])


@dataclass(frozen=True)
class Door:
    rooms: tuple[str, str]
    segment: tuple[tuple[float, float], tuple[float, float]]

    @property
    def width_m(self) -> float:
        (x0, y0), (x1, y1) = self.segment
        return math.hypot(x1 - x0, y1 - y0)

    def midpoint(self) -> tuple[float, float]:
        (x0, y0), (x1, y1) = self.segment
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))


@dataclass(frozen=True)
class HouseObject:
    id: str
    category: str
    room: str
    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float
    height: float

    def footprint(self) -> np.ndarray:
        """Corners (4, 2) of the object's rotated rectangle, counter-clockwise; size[0] runs along yaw."""
        return oriented_rectangle(self.center, self.size, self.yaw)


@dataclass(frozen=True)
class House:
    name: str
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    objects: tuple[HouseObject, ...] = field(default_factory=tuple)

    def room(self, room_id: str) -> Room:
        for room in self.rooms:
            if room.id == room_id:
                return room
        raise KeyError(room_id)

    def objects_in(self, room_id: str) -> tuple[HouseObject, ...]:
        return tuple(o for o in self.objects if o.room == room_id)

    def categories(self) -> frozenset[str]:
        return frozenset(o.category for o in self.objects)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all room polygons."""
        pts = np.concatenate([r.vertices() for r in self.rooms])
        return (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a house file's `H.episodes.json`."""

    episode_id: str
    start: tuple[float, float]
    heading_rad: float
    object_category: str


# ----------------------------------------------------------------------------------------------------
# Planar geometry helpers (vectorised; used by validation, the generator, the plot and the raster).


def polygon_signed_area(vertices: np.ndarray) -> float:
    """Shoelace area: positive for counter-clockwise vertex order."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_centroid(vertices: np.ndarray) -> tuple[float, float]:
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    if abs(area) < 1e-12:
        return float(x.mean()), float(y.mean())
    return float(((x + xn) * cross).sum() / (6 * area)), float(((y + yn) * cross).sum() / (6 * area))


def points_in_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Even-odd rule for many points at once: (m, 2) points -> (m,) bool."""
    px = points[:, 0][:, None]
    py = points[:, 1][:, None]
    x0, y0 = vertices[:, 0][None, :], vertices[:, 1][None, :]
    x1, y1 = np.roll(vertices[:, 0], -1)[None, :], np.roll(vertices[:, 1], -1)[None, :]
    straddles = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    crossings = straddles & (px < x_cross)
    return (crossings.sum(axis=1) % 2) == 1


def oriented_rectangle(center: Sequence[float], size: Sequence[float], yaw_rad: float) -> np.ndarray:
    """Corners (4, 2), counter-clockwise, of a rectangle whose size[0] runs along yaw."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    along = np.array([c, s]) * (size[0] / 2.0)
    across = np.array([-s, c]) * (size[1] / 2.0)
    ctr = np.asarray(center, dtype=np.float64)
    return np.stack([ctr - along - across, ctr + along - across, ctr + along + across, ctr - along + across])


def _cross2(ax, ay, bx, by):
    return ax * by - ay * bx


def polygon_self_intersections(vertices: np.ndarray, eps_m: float = VERTEX_EPS_M) -> list[tuple[int, int]]:
    """Pairs (i, j) of non-adjacent edges that touch or cross (edge i joins vertex i to i+1)."""
    n = len(vertices)
    if n < 4:
        return []
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the first and last edges share vertex 0
    i, j = i[keep], j[keep]
    p, p2, q, q2 = a[i], b[i], a[j], b[j]
    r = p2 - p
    s = q2 - q
    d1 = _cross2(r[:, 0], r[:, 1], q[:, 0] - p[:, 0], q[:, 1] - p[:, 1])
    d2 = _cross2(r[:, 0], r[:, 1], q2[:, 0] - p[:, 0], q2[:, 1] - p[:, 1])
    d3 = _cross2(s[:, 0], s[:, 1], p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])
    d4 = _cross2(s[:, 0], s[:, 1], p2[:, 0] - q[:, 0], p2[:, 1] - q[:, 1])
    len_r = np.hypot(r[:, 0], r[:, 1])
    len_s = np.hypot(s[:, 0], s[:, 1])
    tol_r = eps_m * np.maximum(len_r, 1e-12)
    tol_s = eps_m * np.maximum(len_s, 1e-12)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0) & (np.abs(d1) > tol_r) & (np.abs(d2) > tol_r) & (
        np.abs(d3) > tol_s) & (np.abs(d4) > tol_s)

    def on_segment(pt, seg_a, seg_b, d, tol):
        lo = np.minimum(seg_a, seg_b) - eps_m
        hi = np.maximum(seg_a, seg_b) + eps_m
        inside = np.all((pt >= lo) & (pt <= hi), axis=1)
        return (np.abs(d) <= tol) & inside

    touching = (on_segment(q, p, p2, d1, tol_r) | on_segment(q2, p, p2, d2, tol_r)
                | on_segment(p, q, q2, d3, tol_s) | on_segment(p2, q, q2, d4, tol_s))
    hits = np.flatnonzero(proper | touching)
    return [(int(i[k]), int(j[k])) for k in hits]


def segment_on_outline(segment: np.ndarray, vertices: np.ndarray, tolerance_m: float = WALL_TOLERANCE_M) -> bool:
    """Whether the whole segment (2, 2) lies on the polygon's outline, within tolerance.

    Edges parallel to and within tolerance of the segment's line cover intervals of it; the union of
    those intervals must cover the segment. Collinear extra vertices (T-junctions) are thus fine.
    """
    p0, p1 = segment[0], segment[1]
    length = float(np.hypot(*(p1 - p0)))
    if length <= VERTEX_EPS_M:
        return False
    u = (p1 - p0) / length
    nrm = np.array([-u[1], u[0]])
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    off_a = (a - p0) @ nrm
    off_b = (b - p0) @ nrm
    near = (np.abs(off_a) <= tolerance_m) & (np.abs(off_b) <= tolerance_m)
    ta = (a - p0) @ u
    tb = (b - p0) @ u
    lo = np.clip(np.minimum(ta, tb)[near], 0.0, length)
    hi = np.clip(np.maximum(ta, tb)[near], 0.0, length)
    order = np.argsort(lo)
    covered_to = 0.0
    for start, end in zip(lo[order], hi[order]):
        if start > covered_to + tolerance_m:
            return False
        covered_to = max(covered_to, end)
    return covered_to >= length - tolerance_m


def wall_segments(house: House, tolerance_m: float = WALL_TOLERANCE_M) -> list[tuple[np.ndarray, np.ndarray]]:
    """Room outline edges with the door openings cut out: the walls to draw, render and rasterise.

    Shared walls appear once per room (twice in all); each copy has the door gap cut out.
    """
    doors = [np.asarray(d.segment, dtype=np.float64) for d in house.doors]
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    for room in house.rooms:
        verts = room.vertices()
        for a, b in zip(verts, np.roll(verts, -1, axis=0)):
            length = float(np.hypot(*(b - a)))
            if length <= 0:
                continue
            u = (b - a) / length
            n = np.array([-u[1], u[0]])
            cuts = []
            for seg in doors:
                if np.all(np.abs((seg - a) @ n) <= tolerance_m):
                    t = np.sort((seg - a) @ u)
                    if t[1] > 0 and t[0] < length:
                        cuts.append((max(t[0], 0.0), min(t[1], length)))
            start = 0.0
            for lo, hi in sorted(cuts):
                if lo > start:
                    pieces.append((a + u * start, a + u * lo))
                start = max(start, hi)
            if start < length:
                pieces.append((a + u * start, b))
    return pieces


# ----------------------------------------------------------------------------------------------------
# Validation


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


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
    """Check a house against `lfg-house/1` (DESIGN section 4); raise HouseFormatError on the first problem.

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


# ----------------------------------------------------------------------------------------------------
# dict / JSON


def house_to_dict(house: House) -> dict:
    """The `lfg-house/1` dict of a house (JSON-ready: lists and floats)."""
    return {
        "format": HOUSE_FORMAT,
        "name": house.name,
        "rooms": [{"id": r.id, "type": r.type, "polygon": [[float(x), float(y)] for x, y in r.polygon]}
                  for r in house.rooms],
        "doors": [{"rooms": list(d.rooms), "segment": [[float(x), float(y)] for x, y in d.segment]}
                  for d in house.doors],
        "objects": [{"id": o.id, "category": o.category, "room": o.room,
                     "center": [float(o.center[0]), float(o.center[1])],
                     "size": [float(o.size[0]), float(o.size[1])],
                     "yaw": float(o.yaw), "height": float(o.height)} for o in house.objects],
    }


def _require(d: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(d, dict):
        raise HouseFormatError(f"{where}: expected an object, got {type(d).__name__}")
    if key not in d:
        raise HouseFormatError(f"{where}: missing key '{key}'")
    value = d[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise HouseFormatError(f"{where}: '{key}' must be {names}, got {type(value).__name__}")
    return value


def _number(value: Any, where: str) -> float:
    if not _is_number(value):
        raise HouseFormatError(f"{where}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise HouseFormatError(f"{where}: number is not finite ({value!r})")
    return number


def _point(value: Any, where: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise HouseFormatError(f"{where}: expected [x, y], got {value!r}")
    return (_number(value[0], where), _number(value[1], where))


def _numbers(value: Any, count: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != count:
        raise HouseFormatError(f"{where}: expected {count} numbers, got {value!r}")
    return tuple(_number(v, where) for v in value)


def _room_from_dict(d: Any, index: int) -> Room:
    where = f"rooms[{index}]"
    room_id = _require(d, "id", str, where)
    where = f"room '{room_id}'"
    room_type = _require(d, "type", str, where)
    polygon = _require(d, "polygon", list, where)
    points = tuple(_point(p, f"{where}: polygon vertex {k}") for k, p in enumerate(polygon))
    return Room(id=room_id, type=room_type, polygon=points)


def _door_from_dict(d: Any, index: int) -> Door:
    where = f"door {index}"
    names = _require(d, "rooms", list, where)
    if len(names) != 2 or not all(isinstance(n, str) for n in names):
        raise HouseFormatError(f"{where}: 'rooms' must be two room ids, got {names!r}")
    where = f"door {index} ({names[0]}-{names[1]})"
    segment = _require(d, "segment", list, where)
    if len(segment) != 2:
        raise HouseFormatError(f"{where}: segment must be two points [[x, y], [x, y]]")
    points = tuple(_point(p, f"{where}: segment point {k}") for k, p in enumerate(segment))
    return Door(rooms=(names[0], names[1]), segment=(points[0], points[1]))


def _object_from_dict(d: Any, index: int) -> HouseObject:
    where = f"objects[{index}]"
    obj_id = _require(d, "id", str, where)
    where = f"object '{obj_id}'"
    category = _require(d, "category", str, where)
    room = _require(d, "room", str, where)
    center = _point(_require(d, "center", list, where), f"{where}: center")
    size = _numbers(_require(d, "size", list, where), 2, f"{where}: size")
    yaw = _number(_require(d, "yaw", (int, float), where), f"{where}: yaw")
    height = _number(_require(d, "height", (int, float), where), f"{where}: height")
    return HouseObject(id=obj_id, category=category, room=room, center=center, size=(size[0], size[1]),
                       yaw=yaw, height=height)


def house_from_dict(d: Any, wall_tolerance_m: float = WALL_TOLERANCE_M) -> House:
    """Parse and validate an `lfg-house/1` dict; raises HouseFormatError naming the first problem."""
    if not isinstance(d, dict):
        raise HouseFormatError(f"house: expected a JSON object, got {type(d).__name__}")
    fmt = d.get("format")
    if fmt != HOUSE_FORMAT:
        raise HouseFormatError(f"house: format is {fmt!r}, expected {HOUSE_FORMAT!r}")
    name = _require(d, "name", str, "house")
    rooms = tuple(_room_from_dict(r, k) for k, r in enumerate(_require(d, "rooms", list, "house")))
    doors = tuple(_door_from_dict(x, k) for k, x in enumerate(_require(d, "doors", list, "house")))
    objects_raw = d.get("objects", [])
    if not isinstance(objects_raw, list):
        raise HouseFormatError("house: 'objects' must be list")
    objects = tuple(_object_from_dict(o, k) for k, o in enumerate(objects_raw))
    house = House(name=name, rooms=rooms, doors=doors, objects=objects)
    validate_house(house, wall_tolerance_m)
    return house


def _compact_json(d: dict) -> str:
    """JSON with one line per room, door, object or episode, so files are easy to read and diff."""
    lines = ["{"]
    keys = list(d)
    for k, key in enumerate(keys):
        comma = "," if k < len(keys) - 1 else ""
        value = d[key]
        if isinstance(value, list) and value and isinstance(value[0], dict):
            lines.append(f"  {json.dumps(key)}: [")
            items = [json.dumps(item, allow_nan=False) for item in value]
            lines.extend(f"    {item}," for item in items[:-1])
            lines.append(f"    {items[-1]}")
            lines.append(f"  ]{comma}")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value, allow_nan=False)}{comma}")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _read_json(path: Path, error: type[HouseFormatError]) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from exc


def save_house(house: House, path: str | Path) -> Path:
    """Validate and write a house file; returns the path."""
    validate_house(house)
    path = Path(path)
    path.write_text(_compact_json(house_to_dict(house)), encoding="utf-8")
    return path


def load_house(path: str | Path, wall_tolerance_m: float = WALL_TOLERANCE_M) -> House:
    """Read and validate a house file."""
    path = Path(path)
    try:
        return house_from_dict(_read_json(path, HouseFormatError), wall_tolerance_m)
    except HouseFormatError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise HouseFormatError(f"{path}: {exc}") from exc


# ----------------------------------------------------------------------------------------------------
# Episodes


def episodes_path_for(house_path: str | Path) -> Path:
    """`H.episodes.json` beside a house file `H.json`."""
    house_path = Path(house_path)
    stem = house_path.stem if house_path.suffix == ".json" else house_path.name
    return house_path.with_name(f"{stem}.episodes.json")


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


def episodes_to_list(episodes: Sequence[EpisodeSpec]) -> list[dict]:
    return [{"episode_id": e.episode_id, "start": [float(e.start[0]), float(e.start[1])],
             "heading_rad": float(e.heading_rad), "object_category": e.object_category} for e in episodes]


def episodes_from_list(items: Any) -> list[EpisodeSpec]:
    """Parse and validate the JSON list of an `H.episodes.json` file."""
    if not isinstance(items, list):
        raise EpisodeFormatError(f"episodes: expected a JSON list, got {type(items).__name__}")
    episodes = []
    for index, item in enumerate(items):
        where = f"episodes[{index}]"
        try:
            episode_id = _require(item, "episode_id", str, where)
            where = f"episode '{episode_id}'"
            start = _point(_require(item, "start", list, where), f"{where}: start")
            heading = _number(_require(item, "heading_rad", (int, float), where), f"{where}: heading_rad")
            category = _require(item, "object_category", str, where)
        except EpisodeFormatError:
            raise
        except HouseFormatError as exc:
            raise EpisodeFormatError(str(exc)) from exc
        episodes.append(EpisodeSpec(episode_id=episode_id, start=start, heading_rad=heading,
                                    object_category=category))
    validate_episodes(episodes)
    return episodes


def save_episodes(episodes: Sequence[EpisodeSpec], path: str | Path) -> Path:
    """Validate and write an episodes file; returns the path."""
    validate_episodes(episodes)
    path = Path(path)
    items = [json.dumps(item, allow_nan=False) for item in episodes_to_list(episodes)]
    body = "[\n" + ",\n".join(f"  {item}" for item in items) + "\n]\n" if items else "[]\n"
    path.write_text(body, encoding="utf-8")
    return path


def load_episodes(path: str | Path) -> list[EpisodeSpec]:
    """Read and validate an episodes file (start reachability is checked by the simulator's raster)."""
    path = Path(path)
    try:
        return episodes_from_list(_read_json(path, EpisodeFormatError))
    except EpisodeFormatError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise EpisodeFormatError(f"{path}: {exc}") from exc
