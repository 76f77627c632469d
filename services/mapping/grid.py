"""Depth frames to a 2-D occupancy grid (docs/method.md, "Mapping"; after SemExp / Gervet et al.).

Every depth pixel is lifted to a world point (x, y, height above the floor). Points in the
obstacle height band mark their cell OCCUPIED; the floor the camera saw between itself and the
first obstacle of every pixel column is filled FREE as one "scan" polygon. Cell codes are the
uint8 wire format of the occupancy grid: ``UNKNOWN, FREE, OCCUPIED = 0, 1, 2``.

Free-space rule for a pixel column (a vertical plane through the camera, so one bearing):

- it has obstacle points: free up to the nearest one (z-depth);
- it has no obstacle point but at least one valid reading: free up to the camera's maximum depth.
  Its pixels without a reading then look past the maximum range (as Habitat's far walls do), and
  every obstacle taller than the height band's bottom closer than the maximum range would have
  crossed one of the column's rays;
- it has no valid reading at all: nothing is freed. With the floor visible from about 1.4 m, an
  all-empty column means the view is blocked closer than the minimum depth (a wall right in
  front of the robot) or the sensor dropped out; freeing it would punch free space through walls.

A depth value of 0 (no reading), NaN or anything outside [min_depth, max_depth] is never an
obstacle.

Two repairs keep walls tight, so frontiers do not appear along them: the nearest obstacle points
of neighbouring columns closer than ``max_wall_gap_m`` are joined by OCCUPIED lines (a wall seen
at a grazing angle is sampled more sparsely than one cell), and cells that the polygon's
rasterised edge touches beyond their column's free range are not freed. The blind zone in front
of the camera (no floor closer than about 1.4 m, no low obstacle closer than the lowest ray) is
freed with the rest of the scan, as SemExp does; collision recovery (mark_occupied) catches what
hides there. Evidence is not decayed: once OCCUPIED, a cell stays OCCUPIED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from shared.geometry import FREE, OCCUPIED, ROBOT_RADIUS_M, UNKNOWN, CameraModel, GridSpec, Pose2D

OBSTACLE_MIN_HEIGHT_M = 0.1  # points above the floor noise
MAX_WALL_GAP_M = 0.25  # obstacle points of neighbouring columns closer than this are one surface
DEFAULT_GRID_SIZE_M = 40.0
DEFAULT_CELL_M = 0.05  # 5 cm cells, as SemExp
_FILL_SHIFT_BITS = 4  # sub-cell precision of the scan polygon's vertices (1/16 cell)
_RING_KERNEL = np.ones((3, 3), dtype=np.uint8)  # erosion that leaves the scan's boundary ring
_APEX_FORWARD_M = 1e-6  # cells at or behind the camera belong to the scan's apex (the footprint)

Backend = Literal["numpy", "torch"]


class MappingInputError(ValueError):
    """Input to the mapping core that does not fit its contract."""


class DepthShapeError(MappingInputError):
    """A depth image whose shape differs from the camera's."""


class GridShapeError(MappingInputError):
    """A cell array whose shape or dtype does not match its GridSpec."""


class UnknownBackendError(MappingInputError):
    """A projection backend other than "numpy" or "torch"."""


def grid_spec_around(
    x_m: float, y_m: float, size_m: float = DEFAULT_GRID_SIZE_M, cell_m: float = DEFAULT_CELL_M
) -> GridSpec:
    """Square grid of side ``size_m`` centred on a start position (the map of one episode)."""
    if not (cell_m > 0.0 and math.isfinite(cell_m)):
        raise MappingInputError(f"cell_m must be positive, got {cell_m}")
    if not (size_m >= cell_m and math.isfinite(size_m)):
        raise MappingInputError(f"size_m must be at least one cell ({cell_m} m), got {size_m}")
    if not (math.isfinite(x_m) and math.isfinite(y_m)):
        raise MappingInputError(f"start position must be finite, got ({x_m}, {y_m})")
    cells = int(round(size_m / cell_m))
    half_m = cells * cell_m / 2.0
    return GridSpec(origin_x_m=x_m - half_m, origin_y_m=y_m - half_m, cell_m=cell_m, rows=cells, cols=cells)


@dataclass(frozen=True, eq=False)
class ProjectedPoints:
    """World points of the valid pixels of one depth frame, in row-major pixel order.

    ``depth_m`` is the z-depth the point came from; ``row_px``/``col_px`` locate its pixel.
    """

    x_m: np.ndarray  # float64 [N]
    y_m: np.ndarray  # float64 [N]
    height_m: np.ndarray  # float64 [N], above the floor
    depth_m: np.ndarray  # float64 [N]
    row_px: np.ndarray  # int64 [N]
    col_px: np.ndarray  # int64 [N]

    def __len__(self) -> int:
        return int(self.x_m.shape[0])


def _check_depth_shape(depth_shape: tuple[int, ...], camera: CameraModel) -> None:
    if tuple(depth_shape) != (camera.height_px, camera.width_px):
        raise DepthShapeError(
            f"depth image has shape {tuple(depth_shape)}, camera expects "
            f"({camera.height_px}, {camera.width_px}) (rows, cols)"
        )


def _project_numpy(depth_m: np.ndarray, pose: Pose2D, camera: CameraModel) -> ProjectedPoints:
    """Reference path: CameraModel.backproject, restricted to the valid pixels."""
    depth = np.asarray(depth_m)
    x, y, height = camera.backproject(depth, pose)
    rows, cols = np.nonzero(np.isfinite(x))
    return ProjectedPoints(
        x_m=x[rows, cols],
        y_m=y[rows, cols],
        height_m=height[rows, cols],
        depth_m=depth[rows, cols].astype(np.float64),
        row_px=rows.astype(np.int64),
        col_px=cols.astype(np.int64),
    )


def _project_torch(depth_m: Any, pose: Pose2D, camera: CameraModel, device: str | None) -> ProjectedPoints:
    """Same numbers as the numpy path, computed with torch (e.g. on the robot's GPU).

    The per-pixel work runs in float32 relative to the camera; the pose offset is added in
    float64 afterwards, so world coordinates far from the origin keep sub-millimetre precision.
    """
    import torch  # deferred: importing torch costs about a second and most services never need it

    z_all = torch.as_tensor(depth_m, device=device).to(torch.float32)
    valid = (z_all >= camera.min_depth_m) & (z_all <= camera.max_depth_m)  # NaN compares False
    pixel_index = torch.nonzero(valid)  # row-major, like numpy.nonzero
    rows = pixel_index[:, 0]
    cols = pixel_index[:, 1]
    z = z_all[rows, cols]
    left = (camera.cx - cols.to(torch.float32)) * z / camera.focal_px
    up = (camera.cy - rows.to(torch.float32)) * z / camera.focal_y_px
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    dx = z * c - left * s
    dy = z * s + left * c
    stacked = torch.stack((dx, dy, up, z)).cpu().numpy().astype(np.float64)
    return ProjectedPoints(
        x_m=pose.x_m + stacked[0],
        y_m=pose.y_m + stacked[1],
        height_m=camera.height_m + stacked[2],
        depth_m=stacked[3],
        row_px=rows.cpu().numpy().astype(np.int64),
        col_px=cols.cpu().numpy().astype(np.int64),
    )


def project_depth(
    depth_m: Any,
    pose: Pose2D,
    camera: CameraModel,
    backend: Backend = "numpy",
    device: str | None = None,
) -> ProjectedPoints:
    """World x, y and height of every valid depth pixel (conventions of shared.geometry).

    ``backend="torch"`` accepts a numpy array or a torch tensor and runs on ``device`` (default:
    the tensor's own device, CPU for numpy input); it agrees with numpy within 1e-4 m. On a
    2-core CPU numpy is the faster of the two at 160x120.
    """
    _check_depth_shape(tuple(depth_m.shape), camera)
    if backend == "numpy":
        return _project_numpy(depth_m, pose, camera)
    if backend == "torch":
        return _project_torch(depth_m, pose, camera, device)
    raise UnknownBackendError(f"backend must be 'numpy' or 'torch', got {backend!r}")


def _columns_blocked_near(depth_m: Any, camera: CameraModel) -> np.ndarray:
    """Columns where a downward ray that should have met the floor within range read nothing.

    Such a ray was stopped closer than the minimum depth (furniture right in front of the camera):
    the column's other readings (a wall above it, say) must not free the floor behind it.
    """
    depth = depth_m.detach().cpu().numpy() if hasattr(depth_m, "detach") else np.asarray(depth_m)
    floor_in_range = camera.row_tangents() < -camera.height_m / camera.max_depth_m
    missing = ~((depth >= camera.min_depth_m) & (depth <= camera.max_depth_m))
    return (missing & floor_in_range[:, None]).any(axis=0)


class OccupancyGrid:
    """The obstacle map of one episode: uint8 cells coded UNKNOWN / FREE / OCCUPIED.

    Once OCCUPIED, a cell stays OCCUPIED (later free-space fills never clear it), except inside
    the agent's own footprint, which is physically empty while the robot stands on it.
    """

    def __init__(self, spec: GridSpec, backend: Backend = "numpy", device: str | None = None) -> None:
        if backend not in ("numpy", "torch"):
            raise UnknownBackendError(f"backend must be 'numpy' or 'torch', got {backend!r}")
        if spec.rows <= 0 or spec.cols <= 0:
            raise GridShapeError(f"grid must have at least one cell, got {spec.rows}x{spec.cols}")
        self.spec = spec
        self.backend: Backend = backend
        self.device = device
        self.cells = np.full(spec.shape, UNKNOWN, dtype=np.uint8)

    def integrate(
        self,
        depth_m: Any,
        pose: Pose2D,
        camera: CameraModel,
        obstacle_min_height_m: float = OBSTACLE_MIN_HEIGHT_M,
        obstacle_max_height_m: float | None = None,
        agent_radius_m: float = ROBOT_RADIUS_M,
        max_wall_gap_m: float = MAX_WALL_GAP_M,
    ) -> None:
        """Fuse one depth frame taken at ``pose``.

        ``obstacle_max_height_m=None`` uses the camera height (obstacles lie
        between about 0.1 m and the camera height; SemExp uses the agent height); points above
        it are overhangs the robot passes under. Points and free space outside the grid are
        ignored.
        """
        max_height_m = camera.height_m if obstacle_max_height_m is None else obstacle_max_height_m
        if not obstacle_min_height_m < max_height_m:
            raise MappingInputError(
                f"obstacle height band is empty: [{obstacle_min_height_m}, {max_height_m}] m"
            )
        points = project_depth(depth_m, pose, camera, backend=self.backend, device=self.device)
        is_obstacle = (points.height_m >= obstacle_min_height_m) & (points.height_m <= max_height_m)
        self._mark_obstacles(points.x_m[is_obstacle], points.y_m[is_obstacle])
        free_range_m, nearest_obstacle_m = self._column_ranges(points, is_obstacle, camera)
        free_range_m[_columns_blocked_near(depth_m, camera)] = 0.0
        self._close_wall_gaps(nearest_obstacle_m, pose, camera, max_wall_gap_m)
        self._fill_scan(free_range_m, pose, camera)
        self._clear_footprint(pose, agent_radius_m)

    def _mark_obstacles(self, x_m: np.ndarray, y_m: np.ndarray) -> None:
        rows, cols = self.spec.world_to_cell(x_m, y_m)
        inside = self.spec.contains(rows, cols)
        self.cells[rows[inside], cols[inside]] = OCCUPIED

    @staticmethod
    def _column_ranges(
        points: ProjectedPoints, is_obstacle: np.ndarray, camera: CameraModel
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per pixel column: z-depth of free floor (module docstring has the rule) and of the
        nearest obstacle (inf where none)."""
        width = camera.width_px
        has_reading = np.zeros(width, dtype=bool)
        has_reading[points.col_px] = True
        # Scatter obstacle depths into a dense image and reduce along rows (faster than
        # numpy.minimum.at).
        dense = np.full((camera.height_px, width), np.inf)
        dense[points.row_px[is_obstacle], points.col_px[is_obstacle]] = points.depth_m[is_obstacle]
        nearest_obstacle_m = dense.min(axis=0)
        free_range_m = np.minimum(np.where(has_reading, camera.max_depth_m, 0.0), nearest_obstacle_m)
        return free_range_m, nearest_obstacle_m

    def _close_wall_gaps(
        self, nearest_obstacle_m: np.ndarray, pose: Pose2D, camera: CameraModel, max_wall_gap_m: float
    ) -> None:
        """Join the nearest obstacle points of neighbouring columns that are at most
        ``max_wall_gap_m`` apart with OCCUPIED lines.

        Seen at a grazing angle, a wall's points fall more than a cell apart; the unmarked cells
        between them would sit next to FREE cells and form spurious frontiers along every wall.
        A gap narrower than the robot cannot be passed, so closing it loses no free space.
        """
        if max_wall_gap_m <= 0.0:
            return
        u = np.arange(camera.width_px, dtype=np.float64)
        seen = np.isfinite(nearest_obstacle_m)
        z = np.where(seen, nearest_obstacle_m, 0.0)
        left_m = (camera.cx - u) * z / camera.focal_px
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x_m = pose.x_m + z * c - left_m * s
        y_m = pose.y_m + z * s + left_m * c
        gap_m = np.hypot(np.diff(x_m), np.diff(y_m))
        joined = np.flatnonzero(seen[:-1] & seen[1:] & (gap_m <= max_wall_gap_m))
        if joined.size == 0:
            return
        spec = self.spec
        scale = float(1 << _FILL_SHIFT_BITS)
        col_f = np.rint(((x_m - spec.origin_x_m) / spec.cell_m - 0.5) * scale).astype(np.int32)
        row_f = np.rint(((y_m - spec.origin_y_m) / spec.cell_m - 0.5) * scale).astype(np.int32)
        segments = np.stack(
            (np.stack((col_f[joined], row_f[joined]), axis=1),
             np.stack((col_f[joined + 1], row_f[joined + 1]), axis=1)),
            axis=1,
        )  # [n, 2 end points, (col, row)]
        # Drawn straight into the grid (C-contiguous uint8); cv2 clips lines at the grid's edge.
        cv2.polylines(self.cells, list(segments), False, OCCUPIED, thickness=1, lineType=cv2.LINE_8,
                      shift=_FILL_SHIFT_BITS)

    def _fill_scan(self, free_range_m: np.ndarray, pose: Pose2D, camera: CameraModel) -> None:
        """Fill the polygon camera -> per-column free end points as FREE, keeping OCCUPIED cells."""
        if not np.any(free_range_m > 0.0):
            return
        spec = self.spec
        u = np.arange(camera.width_px, dtype=np.float64)
        left_m = (camera.cx - u) * free_range_m / camera.focal_px
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        xs = np.concatenate(([pose.x_m], pose.x_m + free_range_m * c - left_m * s))
        ys = np.concatenate(([pose.y_m], pose.y_m + free_range_m * s + left_m * c))
        # Continuous cell coordinates with cell centres on integers (cv2's pixel convention).
        col_f = (xs - spec.origin_x_m) / spec.cell_m - 0.5
        row_f = (ys - spec.origin_y_m) / spec.cell_m - 0.5
        col0 = max(int(math.floor(col_f.min())), 0)
        col1 = min(int(math.ceil(col_f.max())) + 1, spec.cols)
        row0 = max(int(math.floor(row_f.min())), 0)
        row1 = min(int(math.ceil(row_f.max())) + 1, spec.rows)
        if col0 >= col1 or row0 >= row1:
            return  # the whole scan lies outside the grid
        scale = float(1 << _FILL_SHIFT_BITS)
        vertices = np.stack(((col_f - col0) * scale, (row_f - row0) * scale), axis=1)
        mask = np.zeros((row1 - row0, col1 - col0), dtype=np.uint8)
        cv2.fillPoly(mask, [np.round(vertices).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=_FILL_SHIFT_BITS)
        self._trim_scan_boundary(mask, row0, col0, free_range_m, pose, camera)
        window = self.cells[row0:row1, col0:col1]
        window[(mask == 1) & (window != OCCUPIED)] = FREE

    def _trim_scan_boundary(
        self, mask: np.ndarray, row0: int, col0: int, free_range_m: np.ndarray, pose: Pose2D, camera: CameraModel
    ) -> None:
        """Unset boundary cells of the filled scan whose centres lie beyond their column's free range.

        fillPoly also sets every cell its edges touch, up to about half a cell outside the polygon;
        along an oblique wall those are cells behind the wall, which would turn into FREE cells
        next to the UNKNOWN space behind it (spurious frontiers). Only the boundary ring is
        tested: interior cells are inside the scan by construction.
        """
        boundary = cv2.findNonZero(mask - cv2.erode(mask, _RING_KERNEL))
        if boundary is None:
            return
        boundary = boundary.reshape(-1, 2)
        cols = boundary[:, 0]
        rows = boundary[:, 1]
        x_m, y_m = self.spec.cell_to_world(rows + row0, cols + col0)
        dx = x_m - pose.x_m
        dy = y_m - pose.y_m
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        forward_m = dx * c + dy * s
        left_m = dy * c - dx * s
        ahead = forward_m > _APEX_FORWARD_M
        column = np.zeros(forward_m.shape, dtype=np.int64)
        column[ahead] = np.rint(camera.cx - left_m[ahead] * camera.focal_px / forward_m[ahead]).astype(np.int64)
        np.clip(column, 0, camera.width_px - 1, out=column)
        beyond = ahead & (forward_m > free_range_m[column])
        mask[rows[beyond], cols[beyond]] = 0

    def _clear_footprint(self, pose: Pose2D, agent_radius_m: float) -> None:
        """The robot stands here: its disk is free (the camera sees no floor closer than ~1.4 m)."""
        spec = self.spec
        reach = int(math.ceil(agent_radius_m / spec.cell_m)) + 1
        row_c, col_c = spec.world_to_cell(pose.x_m, pose.y_m)
        rows = np.arange(int(row_c) - reach, int(row_c) + reach + 1)
        cols = np.arange(int(col_c) - reach, int(col_c) + reach + 1)
        rows = rows[(rows >= 0) & (rows < spec.rows)]
        cols = cols[(cols >= 0) & (cols < spec.cols)]
        if rows.size == 0 or cols.size == 0:
            return
        x, y = spec.cell_to_world(rows[:, None], cols[None, :])
        inside = (x - pose.x_m) ** 2 + (y - pose.y_m) ** 2 <= agent_radius_m**2
        self.cells[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1][inside] = FREE
        if spec.contains(row_c, col_c):
            self.cells[row_c, col_c] = FREE  # the robot's own cell, even for a tiny radius

    def mark_occupied(self, rows: Any, cols: Any) -> None:
        """Mark cells OCCUPIED (docs/method.md, "Collision recovery"); cells off the grid are ignored.

        Cells within the agent radius of a later pose are cleared again by integrate(), so mark
        the cells ahead of the robot from beyond its radius.
        """
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        if rows.shape != cols.shape:
            raise MappingInputError(f"rows and cols differ in length: {rows.size} vs {cols.size}")
        inside = self.spec.contains(rows, cols)
        self.cells[rows[inside], cols[inside]] = OCCUPIED

    def mark_occupied_xy(self, x_m: Any, y_m: Any) -> None:
        """mark_occupied() for world points (metres)."""
        rows, cols = self.spec.world_to_cell(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        self.mark_occupied(rows, cols)

    def explored_fraction(self) -> float:
        """Share of the grid's cells that are no longer UNKNOWN."""
        return float(np.count_nonzero(self.cells != UNKNOWN)) / float(self.cells.size)
