"""The `lfg-house/1` house model (docs/simulator.md, "House files (lfg-house/1)"): rooms, doors and objects in metres.

Polygons list each vertex once, counter-clockwise; yaw is radians counter-clockwise from +x and an
object's ``size[0]`` runs along its yaw. Walls follow room outlines except where a door opens them.

Every world (generated or converted) is written to and read from one JSON file so houses can be
inspected, shared and held out; loading validates everything and names the first problem it finds
(``services/sim/house_checks.py``; the planar geometry is in ``services/sim/polygons.py``).
Episodes of a house file ``H.json`` live beside it in ``H.episodes.json``. Whether an episode's start
is reachable needs the rasterised floor and is checked elsewhere.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.sim.house_checks import EpisodeFormatError, HouseFormatError, validate_episodes, validate_house
from services.sim.polygons import (
    WALL_TOLERANCE_M,
    oriented_rectangle,
    points_in_polygon,
    polygon_centroid,
    polygon_signed_area,
)

HOUSE_FORMAT = "lfg-house/1"
MAX_FILE_BYTES = 16_000_000  # house and episodes files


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
# Walls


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


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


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
    size = Path(path).stat().st_size
    if size > MAX_FILE_BYTES:  # a house of real-home size is a few hundred kB
        raise error(f"{path}: {size / 1e6:.1f} MB, more than a house or episodes file may be "
                    f"({MAX_FILE_BYTES / 1e6:.0f} MB)")
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from exc
    except UnicodeDecodeError:
        raise error(f"{path}: not UTF-8 text") from None
    except RecursionError:
        raise error(f"{path}: JSON nested too deeply to be a house or episodes file") from None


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
