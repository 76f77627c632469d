"""Traversability and geodesic distances on the occupancy grid (docs/method.md, "Path planning").

The paper's algorithm "Instantiating LFG" needs dist(f, p), the distance from the agent p to a
frontier f, and a path planner to go to the chosen subgoal. Both come from one geodesic distance
field: Dijkstra on the 8-connected grid (skimage.graph.MCP_Geometric, so a diagonal step costs
sqrt(2) cells) over the cells a robot centre may occupy. Geodesic distance is used rather than
straight-line distance: a frontier behind a wall is as far as the way round it.

Occupancy codes are the MapGrid wire format (shared/messages.py, services/mapping/grid.py):
UNKNOWN = 0, FREE = 1, OCCUPIED = 2. UNKNOWN counts as traversable (optimistic planning, as in
SemExp): the robot may plan through space it has not seen, and the map corrects the plan as it
looks.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from skimage.graph import MCP_Geometric

from shared.geometry import OCCUPIED, ROBOT_RADIUS_M, GridSpec, Pose2D

INFLATION_MARGIN_M = 0.05  # one cell of slack for map and pose error
CROP_MARGIN_M = 1.0  # unknown space kept around the known area, so plans may leave it a little
START_SEARCH_RADIUS_M = 0.4  # > margin + collision patch overlap; see DistanceField
MAX_EXACT_CELLS = 40_000  # above this crop size the field is solved on coarser cells (~12 ms bound)


class PathingError(ValueError):
    """Input to the pathing core that does not fit its contract."""


class AgentOutsideGridError(PathingError):
    """The agent's position lies outside the grid."""


class NoTraversableStartError(PathingError):
    """Neither the agent's cell nor any cell near it is traversable: the robot is boxed in."""


class UnreachableTargetError(PathingError):
    """No traversable path leads from the agent to the requested cell."""


def disc_kernel(radius_cells: float) -> np.ndarray:
    """uint8 structuring element of the cells whose centres lie within radius_cells of the middle."""
    half = int(math.floor(radius_cells))
    offsets = np.arange(-half, half + 1)
    return ((offsets[:, None] ** 2 + offsets[None, :] ** 2) <= radius_cells**2).astype(np.uint8)


def traversable_mask(
    occupancy: np.ndarray,
    extra_obstacles: np.ndarray | None = None,
    cell_m: float = 0.05,
    robot_radius_m: float = ROBOT_RADIUS_M,
    margin_m: float = INFLATION_MARGIN_M,
) -> np.ndarray:
    """Cells where the robot's centre may be: OCCUPIED and extra cells inflated by radius + margin.

    A cell is blocked when its centre lies within robot_radius_m + margin_m of the centre of an
    OCCUPIED cell or an extra obstacle cell (cv2.dilate with a disc). UNKNOWN is traversable.

    extra_obstacles: obstacles the map does not hold (collision recovery), either a bool mask of
    the grid's shape or an int array [K, 2] of (row, col) cells; cells off the grid are ignored.
    """
    occupancy = np.asarray(occupancy)
    if occupancy.ndim != 2:
        raise PathingError(f"occupancy must be 2-D, got shape {occupancy.shape}")
    if cell_m <= 0.0:
        raise PathingError(f"cell_m must be positive, got {cell_m}")
    if robot_radius_m < 0.0 or margin_m < 0.0:
        raise PathingError(f"robot_radius_m and margin_m must be >= 0, got {robot_radius_m}, {margin_m}")
    blocked = (occupancy == OCCUPIED).astype(np.uint8)
    if extra_obstacles is not None:
        blocked[_obstacle_mask(extra_obstacles, occupancy.shape)] = 1
    kernel = disc_kernel((robot_radius_m + margin_m) / cell_m)
    return cv2.dilate(blocked, kernel) == 0


def _obstacle_mask(extra_obstacles: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    extra = np.asarray(extra_obstacles)
    if extra.dtype == np.bool_:
        if extra.shape != shape:
            raise PathingError(f"extra obstacle mask has shape {extra.shape}, grid has {shape}")
        return extra
    if extra.size == 0:
        return np.zeros(shape, dtype=bool)
    if extra.ndim != 2 or extra.shape[1] != 2 or not np.issubdtype(extra.dtype, np.integer):
        raise PathingError(f"extra obstacles must be a bool mask or int cells [K, 2], got {extra.dtype} {extra.shape}")
    rows, cols = extra[:, 0], extra[:, 1]
    inside = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
    mask = np.zeros(shape, dtype=bool)
    mask[rows[inside], cols[inside]] = True
    return mask


class DistanceField:
    """Geodesic distances (metres) from the agent over traversable cells, with path traceback.

    Solved on a crop of the grid: the bounding box of known (non-UNKNOWN) cells and the agent's
    cell, grown by crop_margin_m; everything outside the crop is at infinite distance. When the
    crop holds more than max_exact_cells cells, the field is solved on blocks of k x k cells,
    k = ceil(sqrt(crop cells / max_exact_cells)), so one build stays near 10 ms on large maps
    (MCP costs ~0.3 us per cell; with the default, exact up to a 200 x 200 crop, k = 2 up to
    400 x 400, k = 3 up to 600 x 600). A block is traversable if any of its cells is, which keeps
    narrow doors open but can cut a corner by up to k - 1 cells (5 cm for k = 2, within the
    default inflation margin; 10 cm for k = 3); distances then carry an error of about k cells.
    Blocked cells always read as infinite. Pass known: without it the crop is the whole grid.

    clearance_weight w > 0 makes cells near the blocked zone dearer: a cell d metres from it costs
    1 + w * max(0, 1 - d / clearance_band_m) per metre instead of 1, so paths keep to the middle
    of corridors and doorways instead of grazing walls and corners (the usual decaying cost of a
    costmap's inflation layer). Distances are then in these weighted metres; in open space, further
    than the band from anything blocked, they are plain metres. w = 0 (the default): plain geodesic.

    Start: the agent's own cell. If that cell is blocked (the robot stands in the inflated zone
    next to a wall, or just marked a collision patch ahead of itself), the field starts from the
    nearest traversable cell within start_search_radius_m instead (start_relocated is then True);
    distances are measured from that start cell. If there is none, NoTraversableStartError.
    """

    def __init__(
        self,
        traversable: np.ndarray,
        spec: GridSpec,
        pose: Pose2D,
        known: np.ndarray | None = None,
        crop_margin_m: float = CROP_MARGIN_M,
        start_search_radius_m: float = START_SEARCH_RADIUS_M,
        max_exact_cells: int = MAX_EXACT_CELLS,
        clearance_weight: float = 0.0,
        clearance_band_m: float = 0.25,
    ) -> None:
        traversable = np.asarray(traversable, dtype=bool)
        if traversable.shape != spec.shape:
            raise PathingError(f"traversable mask has shape {traversable.shape}, grid spec has {spec.shape}")
        if known is not None and np.shape(known) != spec.shape:
            raise PathingError(f"known mask has shape {np.shape(known)}, grid spec has {spec.shape}")
        if max_exact_cells < 1:
            raise PathingError(f"max_exact_cells must be >= 1, got {max_exact_cells}")
        if clearance_weight < 0.0 or clearance_band_m <= 0.0:
            raise PathingError(f"clearance_weight must be >= 0 and clearance_band_m > 0, got "
                               f"{clearance_weight}, {clearance_band_m}")
        self.spec = spec
        agent_row, agent_col = (int(v) for v in spec.world_to_cell(pose.x_m, pose.y_m))
        if not spec.contains(agent_row, agent_col):
            raise AgentOutsideGridError(f"agent at ({pose.x_m:.2f}, {pose.y_m:.2f}) m is outside the grid")
        self.agent_cell = (agent_row, agent_col)

        row0, row1, col0, col1 = _crop_box(known, agent_row, agent_col, spec, crop_margin_m)
        self.crop_origin = (row0, col0)
        local_traversable = traversable[row0:row1, col0:col1]
        start_row, start_col = _start_cell(local_traversable, agent_row - row0, agent_col - col0,
                                           start_search_radius_m / spec.cell_m, pose)
        self.start_cell = (start_row + row0, start_col + col0)
        self.start_relocated = self.start_cell != self.agent_cell

        height, width = local_traversable.shape
        self.block_cells = max(1, math.ceil(math.sqrt(height * width / max_exact_cells)))
        block = self.block_cells
        fine_costs = np.where(local_traversable, 1.0, np.inf)
        if clearance_weight > 0.0:
            clearance_m = cv2.distanceTransform(local_traversable.astype(np.uint8), cv2.DIST_L2, 5) * spec.cell_m
            fine_costs += clearance_weight * np.clip(1.0 - clearance_m / clearance_band_m, 0.0, 1.0)
        costs = _coarsen_min(fine_costs, block)
        self._mcp = MCP_Geometric(costs, fully_connected=True)
        coarse_start = ((self.start_cell[0] - row0) // block, (self.start_cell[1] - col0) // block)
        cumulative, _ = self._mcp.find_costs([coarse_start])
        # Kept per block and read per cell on lookup: a planning step looks up a few thousand cells,
        # far fewer than a fine copy of the crop would hold.
        self._block_distance_m = cumulative * (block * spec.cell_m)
        self._traversable = local_traversable

    @property
    def crop_shape(self) -> tuple[int, int]:
        return self._traversable.shape

    def distance_at(self, rows: np.ndarray | int, cols: np.ndarray | int) -> np.ndarray:
        """Geodesic distance (m; clearance-weighted m when clearance_weight > 0) to each cell, broadcast
        over rows and cols (a 0-d array for scalars); inf outside the crop, blocked or unreachable."""
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        rows, cols = np.broadcast_arrays(rows - self.crop_origin[0], cols - self.crop_origin[1])
        height, width = self._traversable.shape
        inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        rows, cols = rows[inside], cols[inside]
        block = self.block_cells
        distance = np.where(self._traversable[rows, cols], self._block_distance_m[rows // block, cols // block], np.inf)
        start_row, start_col = self.start_cell[0] - self.crop_origin[0], self.start_cell[1] - self.crop_origin[1]
        distance[(rows == start_row) & (cols == start_col)] = 0.0
        out = np.full(inside.shape, np.inf)
        out[inside] = distance
        return out

    def path_to(self, row: int, col: int) -> np.ndarray:
        """int64 cells [K, 2] from the start cell to (row, col), both included (MCP traceback).

        Raises UnreachableTargetError for a blocked, unreachable or out-of-crop target.
        """
        if not np.isfinite(self.distance_at(row, col)):
            raise UnreachableTargetError(f"cell ({row}, {col}) is not reachable from {self.start_cell}")
        block = self.block_cells
        row0, col0 = self.crop_origin
        coarse_end = ((row - row0) // block, (col - col0) // block)
        coarse = np.asarray(self._mcp.traceback(coarse_end), dtype=np.int64).reshape(-1, 2)
        # A middle cell of each block, clipped to the crop; the end points are the exact cells.
        height, width = self._traversable.shape
        path = np.empty_like(coarse)
        path[:, 0] = np.minimum(coarse[:, 0] * block + block // 2, height - 1) + row0
        path[:, 1] = np.minimum(coarse[:, 1] * block + block // 2, width - 1) + col0
        path[0] = self.start_cell
        if len(path) == 1 and (int(row), int(col)) != self.start_cell:
            path = np.vstack([path, [[row, col]]])  # target in the start's block
        path[-1] = (row, col)
        return path


def _crop_box(known: np.ndarray | None, agent_row: int, agent_col: int, spec: GridSpec,
              crop_margin_m: float) -> tuple[int, int, int, int]:
    """[row0, row1) x [col0, col1) around the known cells and the agent, grown by the margin."""
    if known is None:
        return 0, spec.rows, 0, spec.cols
    known = np.asarray(known, dtype=bool)
    known_rows = np.flatnonzero(known.any(axis=1))
    known_cols = np.flatnonzero(known.any(axis=0))
    margin = int(math.ceil(crop_margin_m / spec.cell_m))
    lo_row = min(agent_row, known_rows[0]) if known_rows.size else agent_row
    hi_row = max(agent_row, known_rows[-1]) if known_rows.size else agent_row
    lo_col = min(agent_col, known_cols[0]) if known_cols.size else agent_col
    hi_col = max(agent_col, known_cols[-1]) if known_cols.size else agent_col
    return (max(0, lo_row - margin), min(spec.rows, hi_row + margin + 1),
            max(0, lo_col - margin), min(spec.cols, hi_col + margin + 1))


def _start_cell(traversable: np.ndarray, row: int, col: int, radius_cells: float,
                pose: Pose2D) -> tuple[int, int]:
    """The agent's cell if traversable, else the nearest traversable cell within the radius."""
    if traversable[row, col]:
        return row, col
    half = int(math.floor(radius_cells))
    r_lo, r_hi = max(0, row - half), min(traversable.shape[0], row + half + 1)
    c_lo, c_hi = max(0, col - half), min(traversable.shape[1], col + half + 1)
    window = traversable[r_lo:r_hi, c_lo:c_hi]
    d_row = np.arange(r_lo, r_hi)[:, None] - row
    d_col = np.arange(c_lo, c_hi)[None, :] - col
    dist2 = np.where(window & (d_row**2 + d_col**2 <= radius_cells**2), d_row**2 + d_col**2, np.inf)
    if not np.isfinite(dist2).any():
        raise NoTraversableStartError(
            f"no traversable cell within {radius_cells:.1f} cells of the agent at "
            f"({pose.x_m:.2f}, {pose.y_m:.2f}) m")
    best_row, best_col = np.unravel_index(int(np.argmin(dist2)), dist2.shape)  # row-major tie-break
    return int(best_row) + r_lo, int(best_col) + c_lo


def _coarsen_min(values: np.ndarray, block: int) -> np.ndarray:
    """The smallest value of each block x block tile (edges padded with inf): a tile costs what its
    cheapest traversable cell costs, so a tile with any traversable cell stays open."""
    if block == 1:
        return values
    height, width = values.shape
    padded = np.full((-(-height // block) * block, -(-width // block) * block), np.inf)
    padded[:height, :width] = values
    # the minimum over the block x block strided views: about 20x faster than a reshaped min(axis=(1, 3))
    smallest = padded[::block, ::block].copy()
    for row in range(block):
        for col in range(block):
            if row or col:
                np.minimum(smallest, padded[row::block, col::block], out=smallest)
    return smallest
