"""The simulator's world: a 2-D raster of floor, walls and object instances with heights
(docs/simulator.md, "Rendering").

Every world the simulator runs, a generated house or a Gibson semantic map, becomes one `World`: a grid of
5 cm cells whose value says what stands there (open floor, wall/clutter, or object instance k) plus each
instance's category and height. The renderer casts rays through this raster, the motion model checks the
`navigable` mask, and the episode metrics measure geodesic distances over it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import skimage.draw

from services.sim.house import House
from shared.geometry import ROBOT_RADIUS_M, GridSpec

FLOOR_ID = 0
WALL_ID = -1
NO_ROOM = -1
CELL_M = 0.05
WALL_HEIGHT_M = 2.5
WALL_THICKNESS_M = 0.1
HOUSE_MARGIN_CELLS = 4
# Extra clearing on each side of a door's wall band, so a door always cuts the whole drawn wall.
DOOR_CLEARING_PAD_M = 0.05
# Tolerance for cell centres lying exactly on a wall band's edge (float rounding of metre coordinates).
_EDGE_EPS_M = 1e-6


class WorldError(ValueError):
    """A world's arrays or instances are inconsistent."""


@dataclass(frozen=True)
class WorldObject:
    """One object instance of the raster: the cells with value `id` in `World.surface`."""

    id: int
    category: str
    height_m: float
    room: int | None = None
    name: str = ""


@dataclass(frozen=True, eq=False)
class World:
    """Raster world (see module docstring). Cell values: FLOOR_ID, WALL_ID or an instance id >= 1."""

    name: str
    grid: GridSpec
    surface: np.ndarray
    instances: dict[int, WorldObject]
    navigable: np.ndarray
    room_of_cell: np.ndarray
    room_types: dict[int, str] = field(default_factory=dict)
    wall_height_m: float = WALL_HEIGHT_M

    def __post_init__(self) -> None:
        self._check_arrays()
        self._check_instances()
        if np.any(self.navigable & (self.surface != FLOOR_ID)):
            raise WorldError(f"world {self.name!r}: navigable cells must be open floor")

    def _check_arrays(self) -> None:
        """Every array has the grid's shape and its documented dtype."""
        shape = self.grid.shape
        for label, array in (("surface", self.surface), ("navigable", self.navigable),
                             ("room_of_cell", self.room_of_cell)):
            if array.shape != shape:
                raise WorldError(f"world {self.name!r}: {label} has shape {array.shape}, grid is {shape}")
        if self.surface.dtype != np.int32:
            raise WorldError(f"world {self.name!r}: surface must be int32, got {self.surface.dtype}")
        if self.navigable.dtype != np.bool_:
            raise WorldError(f"world {self.name!r}: navigable must be bool, got {self.navigable.dtype}")
        if self.room_of_cell.dtype != np.int16:
            raise WorldError(f"world {self.name!r}: room_of_cell must be int16, got {self.room_of_cell.dtype}")

    def _check_instances(self) -> None:
        """Surface values are walls, floor or listed instances, each keyed by its id and with a height."""
        if self.surface.size and int(self.surface.min()) < WALL_ID:
            raise WorldError(f"world {self.name!r}: surface values below WALL_ID={WALL_ID}")
        unknown = set(np.unique(self.surface[self.surface > FLOOR_ID]).tolist()) - set(self.instances)
        if unknown:
            raise WorldError(f"world {self.name!r}: surface uses instance ids without objects: {sorted(unknown)[:5]}")
        for key, obj in self.instances.items():
            if key != obj.id or key < 1:
                raise WorldError(f"world {self.name!r}: instance key {key} does not match object id {obj.id}")
            if not obj.height_m > 0.0:
                raise WorldError(f"world {self.name!r}: instance {key} ({obj.category}) has height {obj.height_m}")

    def category_mask(self, category: str) -> np.ndarray:
        """Cells covered by any instance of `category` (all False if there is none)."""
        ids = [obj.id for obj in self.instances.values() if obj.category == category]
        if not ids:
            return np.zeros(self.grid.shape, dtype=bool)
        return np.isin(self.surface, ids)

    def categories(self) -> set[str]:
        """Categories of the instances that occupy at least one cell."""
        present = np.unique(self.surface[self.surface > FLOOR_ID]).tolist()
        return {self.instances[i].category for i in present}

    def surface_heights_m(self) -> np.ndarray:
        """Height of every surface value, indexed by value + 1 (index 0: wall, 1: floor, k + 1: instance k)."""
        max_id = max(self.instances, default=0)
        heights = np.zeros(max_id + 2, dtype=np.float32)
        heights[WALL_ID + 1] = self.wall_height_m
        for obj in self.instances.values():
            heights[obj.id + 1] = obj.height_m
        return heights

    def is_navigable_point(self, x_m: float, y_m: float) -> bool:
        """Whether the agent's centre may stand at a world point (False off the grid)."""
        row, col = self.grid.world_to_cell(x_m, y_m)
        row, col = int(row), int(col)
        if not self.grid.contains(row, col):
            return False
        return bool(self.navigable[row, col])


def disc_fits(open_cells: np.ndarray, cell_m: float, radius_m: float) -> np.ndarray:
    """Cells where a disc of radius_m centred on the cell overlaps no cell outside open_cells, nor the grid's edge.

    Clearance is measured from the cell's centre to the near edge of the nearest blocked cell (centre
    distance minus half a cell).
    """
    padded = np.pad(open_cells.astype(np.uint8), 1, constant_values=0)
    centre_dist_cells = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    return (centre_dist_cells - 0.5) * cell_m >= radius_m - 1e-9


def navigable_cells(surface: np.ndarray, cell_m: float, agent_radius_m: float = ROBOT_RADIUS_M) -> np.ndarray:
    """Open-floor cells where the agent's disc overlaps no non-floor cell (nor the grid's edge)."""
    floor = surface == FLOOR_ID
    return floor & disc_fits(floor, cell_m, agent_radius_m)


def make_world(name: str, grid: GridSpec, surface: np.ndarray, instances: dict[int, WorldObject],
               room_of_cell: np.ndarray | None = None, room_types: dict[int, str] | None = None,
               navigable: np.ndarray | None = None, agent_radius_m: float = ROBOT_RADIUS_M,
               wall_height_m: float = WALL_HEIGHT_M) -> World:
    """Build a World from arrays, deriving `navigable` from the agent radius unless it is given."""
    surface = np.ascontiguousarray(surface, dtype=np.int32)
    if navigable is None:
        navigable = navigable_cells(surface, grid.cell_m, agent_radius_m)
    if room_of_cell is None:
        room_of_cell = np.full(grid.shape, NO_ROOM, dtype=np.int16)
    return World(name=name, grid=grid, surface=surface, instances=dict(instances),
                 navigable=np.ascontiguousarray(navigable, dtype=bool),
                 room_of_cell=np.ascontiguousarray(room_of_cell, dtype=np.int16),
                 room_types=dict(room_types or {}), wall_height_m=wall_height_m)


def _polygon_cells(points_xy: np.ndarray, grid: GridSpec) -> np.ndarray:
    """Cells whose centres lie inside a polygon given in world metres."""
    rows_px = (points_xy[:, 1] - grid.origin_y_m) / grid.cell_m - 0.5
    cols_px = (points_xy[:, 0] - grid.origin_x_m) / grid.cell_m - 0.5
    mask = np.zeros(grid.shape, dtype=bool)
    rr, cc = skimage.draw.polygon(rows_px, cols_px, shape=grid.shape)
    mask[rr, cc] = True
    return mask


def _segment_band_cells(grid: GridSpec, a_xy: np.ndarray, b_xy: np.ndarray, half_width_m: float,
                        rounded_ends: bool) -> np.ndarray:
    """Cells whose centres lie within `half_width_m` of the segment a-b: a capsule if `rounded_ends`
    (walls, so outline corners close), else a rectangle ending at a and b (door openings)."""
    mask = np.zeros(grid.shape, dtype=bool)
    reach_m = half_width_m + grid.cell_m
    lo_row, lo_col = grid.world_to_cell(min(a_xy[0], b_xy[0]) - reach_m, min(a_xy[1], b_xy[1]) - reach_m)
    hi_row, hi_col = grid.world_to_cell(max(a_xy[0], b_xy[0]) + reach_m, max(a_xy[1], b_xy[1]) + reach_m)
    r0, c0 = max(int(lo_row), 0), max(int(lo_col), 0)
    r1, c1 = min(int(hi_row) + 1, grid.rows), min(int(hi_col) + 1, grid.cols)
    if r0 >= r1 or c0 >= c1:
        return mask
    xs, ys = grid.cell_to_world(*np.mgrid[r0:r1, c0:c1])
    along = b_xy - a_xy
    t = ((xs - a_xy[0]) * along[0] + (ys - a_xy[1]) * along[1]) / max(float(along @ along), 1e-12)
    t_clamped = np.clip(t, 0.0, 1.0)
    dist_m = np.hypot(xs - (a_xy[0] + t_clamped * along[0]), ys - (a_xy[1] + t_clamped * along[1]))
    band = dist_m <= half_width_m + _EDGE_EPS_M
    if not rounded_ends:
        band &= (t >= 0.0) & (t <= 1.0)
    mask[r0:r1, c0:c1] = band
    return mask


def _rectangle_corners(center_xy: np.ndarray, axis_xy: np.ndarray, half_along_m: float,
                       half_across_m: float) -> np.ndarray:
    """Corners of a rectangle with one side along the unit vector `axis_xy`."""
    normal = np.array([-axis_xy[1], axis_xy[0]])
    return np.array([center_xy + sa * half_along_m * axis_xy + sn * half_across_m * normal
                     for sa, sn in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def world_from_house(house: House, cell_m: float = CELL_M, agent_radius_m: float = ROBOT_RADIUS_M,
                     wall_thickness_m: float = WALL_THICKNESS_M, wall_height_m: float = WALL_HEIGHT_M,
                     margin_cells: int = HOUSE_MARGIN_CELLS) -> World:
    """Rasterise an `lfg-house/1` house.

    Rooms become floor; walls `wall_thickness_m` thick run along every room outline except where a door
    segment opens them; everything outside the rooms is wall, with a margin of wall cells around the house.
    Objects are rotated rectangles (size[0] along yaw) painted largest first, so an object standing on a
    bigger one keeps its own cells; they never replace wall cells. Room indices follow `house.rooms`.
    """
    if not house.rooms:
        raise WorldError(f"house {house.name!r} has no rooms")
    vertices = np.array([v for room in house.rooms for v in room.polygon], dtype=np.float64)
    lo = vertices.min(axis=0) - margin_cells * cell_m
    hi = vertices.max(axis=0) + margin_cells * cell_m
    cols, rows = (int(n) for n in np.ceil((hi - lo) / cell_m - 1e-9))
    grid = GridSpec(origin_x_m=float(lo[0]), origin_y_m=float(lo[1]), cell_m=cell_m, rows=rows, cols=cols)

    room_of_cell = np.full(grid.shape, NO_ROOM, dtype=np.int16)
    room_index = {room.id: k for k, room in enumerate(house.rooms)}
    for k, room in enumerate(house.rooms):
        room_of_cell[_polygon_cells(np.asarray(room.polygon, dtype=np.float64), grid)] = k

    surface = np.where(room_of_cell != NO_ROOM, FLOOR_ID, WALL_ID).astype(np.int32)
    for room in house.rooms:
        polygon = np.asarray(room.polygon, dtype=np.float64)
        for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
            surface[_segment_band_cells(grid, a, b, wall_thickness_m / 2.0, rounded_ends=True)] = WALL_ID
    for opening in house.doors:
        a, b = (np.asarray(p, dtype=np.float64) for p in opening.segment)
        if not np.hypot(*(b - a)) > 0.0:
            raise WorldError(f"house {house.name!r}: door between {opening.rooms} has zero length")
        door = _segment_band_cells(grid, a, b, wall_thickness_m / 2.0 + DOOR_CLEARING_PAD_M, rounded_ends=False)
        surface[door] = FLOOR_ID

    instances: dict[int, WorldObject] = {}
    for k, obj in enumerate(house.objects, start=1):
        instances[k] = WorldObject(id=k, category=obj.category, height_m=float(obj.height),
                                   room=room_index.get(obj.room), name=obj.id)
    areas = [obj.size[0] * obj.size[1] for obj in house.objects]
    for i in sorted(range(len(house.objects)), key=lambda j: -areas[j]):
        obj = house.objects[i]
        axis = np.array([math.cos(obj.yaw), math.sin(obj.yaw)])
        corners = _rectangle_corners(np.asarray(obj.center, dtype=np.float64), axis,
                                     obj.size[0] / 2.0, obj.size[1] / 2.0)
        # Objects never replace walls: a wall behind a couch must stay a full-height wall.
        surface[_polygon_cells(corners, grid) & (surface != WALL_ID)] = i + 1

    room_types = {k: room.type for k, room in enumerate(house.rooms)}
    return make_world(house.name, grid, surface, instances, room_of_cell=room_of_cell, room_types=room_types,
                      agent_radius_m=agent_radius_m, wall_height_m=wall_height_m)
