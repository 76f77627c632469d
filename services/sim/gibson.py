"""Gibson semantic maps (docs/simulator.md, "Gibson semantic maps") as simulator worlds, and Habitat pose conversions.

The floor channel of these maps is the navigable area of the agent's centre (it is derived from Habitat's
navmesh, which is eroded by the agent radius from walls and clutter). The loader widens it by the agent
radius to get the physical open floor the renderer draws; everything else that is not an object is wall or
clutter. Object footprints are not kept clear of it: in the 25 maps 5.2% of the floor channel's cells lie
closer to an object than the agent's radius (a table's projected top, a bed's edge), where the agent's body
would pass through furniture the camera draws as solid. So `World.navigable` is the floor channel less the
cells within the agent's radius of an object (`disc_fits`, as for generated houses); what the
renderer draws is unchanged.
"""

from __future__ import annotations

import gzip
import json
import math
import zipfile
from pathlib import Path

import cv2
import numpy as np

from services.sim.house import EpisodeSpec
from services.sim.world import FLOOR_ID, WALL_ID, World, WorldObject, disc_fits, make_world
from shared.geometry import ROBOT_RADIUS_M, GridSpec

GIBSON_CELL_CM = 5.0
MAX_EPISODES_BYTES = 64_000_000  # unpacked: a scene's Habitat val episodes are a few MB
MAX_MAP_BYTES = 64_000_000  # SemExp's largest Gibson maps are well under 1 MB compressed
# Channel order of the `sem_map` files after the floor channel (README of data/gibson-semmap).
_GIBSON_CATEGORIES = (
    "chair", "couch", "potted plant", "bed", "toilet", "tv", "dining table", "oven", "sink",
    "refrigerator", "book", "clock", "vase", "cup", "bottle",
)
# Plausible heights (m) of the furniture; the maps are 2-D, so these are typical household values.
FURNITURE_HEIGHT_M = {
    "chair": 0.9, "couch": 0.85, "potted plant": 1.0, "bed": 0.6, "toilet": 0.75, "tv": 1.2,
    "dining table": 0.75, "oven": 0.9, "sink": 0.9, "refrigerator": 1.8,
}
# Small things stand on furniture: their height is the support's top plus their own size.
SMALL_ITEM_OWN_HEIGHT_M = {"book": 0.05, "clock": 0.3, "vase": 0.3, "cup": 0.1, "bottle": 0.25}
# Support assumed where no mapped furniture is under or beside a small item (a shelf or counter).
DEFAULT_SUPPORT_HEIGHT_M = 0.8
SUPPORT_SEARCH_CELLS = 2


class GibsonMapError(ValueError):
    """A Gibson `sem_map` file does not have the expected layout."""


def gibson_categories() -> list[str]:
    """Object categories of `sem_map` channels 1-15, in channel order."""
    return list(_GIBSON_CATEGORIES)


def habitat_to_world(position_xyz, origin_cm, cell_cm: float = GIBSON_CELL_CM) -> tuple[float, float]:
    """Habitat position (x, y, z) in metres to our world (x_m, y_m) on a Gibson map.

    The map cell is row = (100 x - origin_cm[1]) / cell_cm, col = (100 z - origin_cm[0]) / cell_cm, and the
    map's grid has origin (0, 0), so x_m = col * cell and y_m = row * cell (a point inside cell (row, col)).
    """
    x, _, z = (float(v) for v in position_xyz)
    row = (100.0 * x - float(origin_cm[1])) / cell_cm
    col = (100.0 * z - float(origin_cm[0])) / cell_cm
    cell_m = cell_cm / 100.0
    return col * cell_m, row * cell_m


def habitat_rotation_to_yaw(quaternion_wxyz) -> float:
    """Habitat agent rotation (w, x, y, z) to our yaw.

    The Habitat heading is h = 2 atan2(q_y, q_w) about the up axis; the agent then faces (-sin h, -cos h) in
    (row, col) of the map, i.e. (dx, dy) = (-cos h, -sin h) in our x = col, y = row frame: yaw = h + pi.
    """
    w, _, y, _ = (float(v) for v in quaternion_wxyz)
    heading = 2.0 * math.atan2(y, w)
    return math.atan2(-math.sin(heading), -math.cos(heading))


def _support_height_m(component: np.ndarray, furniture_heights: np.ndarray) -> float:
    """Top of the tallest furniture under or next to a small item's footprint."""
    kernel = np.ones((2 * SUPPORT_SEARCH_CELLS + 1,) * 2, dtype=np.uint8)
    near = cv2.dilate(component.astype(np.uint8), kernel).astype(bool)
    heights = furniture_heights[near]
    heights = heights[heights > 0.0]
    return float(heights.max()) if heights.size else DEFAULT_SUPPORT_HEIGHT_M


def _read_map(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a Gibson map's npz, refused with one clear line when it is too large or not a plain npz."""
    size = path.stat().st_size
    if size > MAX_MAP_BYTES:
        raise GibsonMapError(f"{path}: {size / 1e6:.1f} MB, more than a Gibson map may be "
                             f"({MAX_MAP_BYTES / 1e6:.0f} MB)")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:  # object arrays are never unpickled
        raise GibsonMapError(f"{path}: not a Gibson map npz of plain arrays ({type(exc).__name__})") from None


def load_gibson_world(path: str | Path, agent_radius_m: float = ROBOT_RADIUS_M,
                      min_instance_cells: int = 1) -> World:
    """Load a Gibson `sem_map` npz as a World (see module docstring).

    Each 8-connected component of an object channel becomes one instance (channel order, then component
    order, gives the ids); where footprints overlap, later channels (the small items) win.
    """
    path = Path(path)
    data = _read_map(path)
    if "sem_map" not in data:
        raise GibsonMapError(f"{path}: no 'sem_map' array (keys: {sorted(data)})")
    sem_map = np.asarray(data["sem_map"])
    cell_cm = float(data["cell_cm"]) if "cell_cm" in data else GIBSON_CELL_CM
    expected_channels = 1 + len(_GIBSON_CATEGORIES)
    if sem_map.ndim != 3 or sem_map.shape[0] != expected_channels:
        raise GibsonMapError(f"{path}: sem_map must be [{expected_channels}, H, W], got {sem_map.shape}")
    if cell_cm <= 0:
        raise GibsonMapError(f"{path}: cell_cm must be positive, got {cell_cm}")
    cell_m = cell_cm / 100.0
    rows, cols = sem_map.shape[1:]
    grid = GridSpec(origin_x_m=0.0, origin_y_m=0.0, cell_m=cell_m, rows=int(rows), cols=int(cols))
    channels = sem_map > 0

    objects = channels[1:].any(axis=0)
    # The floor channel has single-cell holes (sensor noise in the source maps); a robot would not be
    # stopped by them, so close them before using the channel as the navigable area.
    floor = cv2.morphologyEx(channels[0].astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0
    navigable = floor & ~objects
    # Physical open floor: the navigable area widened by the agent radius, minus object footprints.
    off_floor_dist_cells = cv2.distanceTransform((~navigable).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    open_floor = (off_floor_dist_cells * cell_m <= agent_radius_m) & ~objects
    navigable &= disc_fits(~objects, cell_m, agent_radius_m)  # the body overlaps no object
    surface = np.where(open_floor, FLOOR_ID, WALL_ID).astype(np.int32)

    furniture_heights = np.zeros(grid.shape, dtype=np.float32)
    instances: dict[int, WorldObject] = {}
    next_id = 1
    for channel, category in enumerate(_GIBSON_CATEGORIES, start=1):
        count, labels = cv2.connectedComponents(channels[channel].astype(np.uint8), connectivity=8)
        for label in range(1, count):
            component = labels == label
            if int(component.sum()) < min_instance_cells:
                continue
            if category in FURNITURE_HEIGHT_M:
                height_m = FURNITURE_HEIGHT_M[category]
                furniture_heights[component] = np.maximum(furniture_heights[component], height_m)
            else:
                height_m = _support_height_m(component, furniture_heights) + SMALL_ITEM_OWN_HEIGHT_M[category]
            instances[next_id] = WorldObject(id=next_id, category=category, height_m=height_m)
            surface[component] = next_id
            next_id += 1
    present = set(np.unique(surface[surface > FLOOR_ID]).tolist())
    instances = {k: obj for k, obj in instances.items() if k in present}
    return make_world(path.stem, grid, surface, instances, navigable=navigable & (surface == FLOOR_ID),
                      agent_radius_m=agent_radius_m)


def gibson_map_frame(path: str | Path) -> tuple[tuple[float, float], float]:
    """(origin_cm, cell_cm) of a Gibson map: what Habitat positions need to land on its grid."""
    data = _read_map(Path(path))
    if "origin_cm" not in data:
        raise GibsonMapError(f"{path}: no 'origin_cm', so Habitat episodes cannot be placed on it")
    origin = np.asarray(data["origin_cm"], dtype=np.float64).reshape(-1)
    cell_cm = float(data["cell_cm"]) if "cell_cm" in data else GIBSON_CELL_CM
    if origin.size != 2:
        raise GibsonMapError(f"{path}: origin_cm must have 2 values, got {origin.size}")
    return (float(origin[0]), float(origin[1])), cell_cm


def habitat_episodes_path(map_path: Path) -> Path | None:
    """The episodes of a Gibson map, where they lie: `<Scene>.episodes.json` beside it, or Habitat's own
    `<Scene>_episodes.json.gz` beside it or in `content/` beside it, as Habitat's datasets ship them."""
    scene = map_path.stem
    for candidate in (map_path.with_name(f"{scene}.episodes.json"), map_path.with_name(f"{scene}_episodes.json.gz"),
                      map_path.parent / "content" / f"{scene}_episodes.json.gz"):
        if candidate.is_file():
            return candidate
    return None


def _read_episodes_json(path: Path) -> object:
    """A JSON file, gzipped or not, no larger than MAX_EPISODES_BYTES once unpacked."""
    try:
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rb") as f:
            raw = f.read(MAX_EPISODES_BYTES + 1)
        if len(raw) > MAX_EPISODES_BYTES:
            raise GibsonMapError(f"{path}: more than {MAX_EPISODES_BYTES / 1e6:g} MB of episodes")
        return json.loads(raw)
    except (OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise GibsonMapError(f"{path}: not a readable JSON file ({type(exc).__name__}: {exc})"[:300]) from None


def load_habitat_episodes(path: str | Path, origin_cm: tuple[float, float], cell_cm: float = GIBSON_CELL_CM
                          ) -> list[EpisodeSpec]:
    """Habitat ObjectNav episodes (episode_id, start_position [x, y, z] in metres, start_rotation
    [w, x, y, z], object_category), placed on the map's grid. The file is a JSON list, or Habitat's
    `{"episodes": [...]}`, gzipped or not."""
    path = Path(path)
    raw = _read_episodes_json(path)
    if isinstance(raw, dict) and isinstance(raw.get("episodes"), list):
        raw = raw["episodes"]
    if not isinstance(raw, list):
        raise GibsonMapError(f"{path}: expected a list of episodes or {{\"episodes\": [...]}}, got "
                             f"{type(raw).__name__}")
    episodes = []
    for i, item in enumerate(raw):
        try:
            position = [float(v) for v in item["start_position"]]
            rotation = [float(v) for v in item["start_rotation"]]
            if len(position) != 3 or len(rotation) != 4 or not all(map(math.isfinite, position + rotation)):
                raise ValueError("start_position needs 3 and start_rotation 4 finite numbers")
            category = str(item["object_category"])
            if category not in _GIBSON_CATEGORIES[:6]:
                raise ValueError(f"object_category {category!r} is not an ObjectNav goal category")
            x_m, y_m = habitat_to_world(position, origin_cm, cell_cm)
            episodes.append(EpisodeSpec(episode_id=str(item["episode_id"]), start=(x_m, y_m),
                                        heading_rad=habitat_rotation_to_yaw(rotation), object_category=category))
        except (KeyError, TypeError, ValueError) as exc:
            raise GibsonMapError(f"{path}: episode {i}: {exc}") from None
    return episodes
