"""Geometry conventions shared by every service, defined once.

World frame: metres, x to the east, y to the north, yaw in radians counter-clockwise from +x.
Grids: ``grid[row, col]``; the centre of cell (row, col) lies at
``x = origin_x_m + (col + 0.5) * cell_m`` and ``y = origin_y_m + (row + 0.5) * cell_m``, so rows
grow with y (draw grids with ``origin="lower"``).
Camera: pinhole looking along the agent's heading, horizontal optical axis, square pixels.
Depth is z-depth (distance along the optical axis), as Habitat renders it; 0 means "no reading".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# The robot of the Habitat ObjectNav 2022 setup (docs/simulator.md, "The robot"), every service's default
ROBOT_RADIUS_M = 0.18  # the agent's cylinder
FORWARD_STEP_M = 0.25  # MOVE_FORWARD
TURN_DEG = 30.0  # TURN_LEFT, TURN_RIGHT

# Occupancy cell codes: the uint8 wire format of the map grid (mapping writes them, the planner reads them).
UNKNOWN, FREE, OCCUPIED = 0, 1, 2


def wrap_angle(angle_rad: float) -> float:
    """Angle folded into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Pose2D:
    """Agent pose on the floor plane."""

    x_m: float
    y_m: float
    yaw_rad: float

    def forward(self) -> tuple[float, float]:
        return math.cos(self.yaw_rad), math.sin(self.yaw_rad)

    def distance_to(self, other: "Pose2D") -> float:
        return math.hypot(self.x_m - other.x_m, self.y_m - other.y_m)


@dataclass(frozen=True)
class GridSpec:
    """Placement of a 2-D grid in the world (see module docstring for the cell convention)."""

    origin_x_m: float
    origin_y_m: float
    cell_m: float
    rows: int
    cols: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.rows, self.cols

    def world_to_cell(self, x_m, y_m):
        """Cell (row, col) containing a world point; works on scalars and numpy arrays."""
        col = np.floor((np.asarray(x_m) - self.origin_x_m) / self.cell_m).astype(np.int64)
        row = np.floor((np.asarray(y_m) - self.origin_y_m) / self.cell_m).astype(np.int64)
        return row, col

    def cell_to_world(self, row, col):
        """World (x, y) of a cell's centre; works on scalars and numpy arrays."""
        x = self.origin_x_m + (np.asarray(col, dtype=np.float64) + 0.5) * self.cell_m
        y = self.origin_y_m + (np.asarray(row, dtype=np.float64) + 0.5) * self.cell_m
        return x, y

    def window(self, row0: int, col0: int, rows: int, cols: int) -> "GridSpec":
        """The placement in the world of the rows x cols window of this grid that starts at (row0, col0)."""
        return GridSpec(self.origin_x_m + col0 * self.cell_m, self.origin_y_m + row0 * self.cell_m, self.cell_m,
                        rows, cols)

    def contains(self, row, col):
        row = np.asarray(row)
        col = np.asarray(col)
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera of the (simulated or real) robot, in the Habitat ObjectNav setup by default.

    The sim's camera is given by its horizontal field of view (square pixels, principal point at the
    centre); a real camera by its intrinsics (fx, fy, cx, cy from its CameraInfo), which then win.
    """

    width_px: int = 160
    height_px: int = 120
    hfov_deg: float = 79.0
    height_m: float = 0.88
    min_depth_m: float = 0.5
    max_depth_m: float = 5.0
    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None

    @classmethod
    def from_intrinsics(cls, width_px: int, height_px: int, fx_px: float, fy_px: float, cx_px: float, cy_px: float,
                        **rest: float) -> "CameraModel":
        hfov_deg = math.degrees(2.0 * math.atan2(width_px / 2.0, fx_px))
        return cls(width_px=width_px, height_px=height_px, hfov_deg=hfov_deg, fx_px=fx_px, fy_px=fy_px, cx_px=cx_px,
                   cy_px=cy_px, **rest)

    def scaled(self, factor: float) -> "CameraModel":
        """The camera of its images resized by `factor` (pixel centres stay pixel centres)."""
        return CameraModel.from_intrinsics(
            int(round(self.width_px * factor)), int(round(self.height_px * factor)), fx_px=self.focal_px * factor,
            fy_px=self.focal_y_px * factor, cx_px=(self.cx + 0.5) * factor - 0.5, cy_px=(self.cy + 0.5) * factor - 0.5,
            height_m=self.height_m, min_depth_m=self.min_depth_m, max_depth_m=self.max_depth_m)

    @property
    def focal_px(self) -> float:
        """Horizontal focal length (fx)."""
        if self.fx_px is not None:
            return self.fx_px
        return (self.width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def focal_y_px(self) -> float:
        return self.fy_px if self.fy_px is not None else self.focal_px

    @property
    def cx(self) -> float:
        return self.cx_px if self.cx_px is not None else (self.width_px - 1) / 2.0

    @property
    def cy(self) -> float:
        return self.cy_px if self.cy_px is not None else (self.height_px - 1) / 2.0

    def column_angles_rad(self) -> np.ndarray:
        """Bearing of each pixel column relative to the optical axis, positive to the left."""
        u = np.arange(self.width_px, dtype=np.float64)
        return np.arctan((self.cx - u) / self.focal_px)

    def row_tangents(self) -> np.ndarray:
        """tan(elevation) of each pixel row: positive above the horizon."""
        v = np.arange(self.height_px, dtype=np.float64)
        return (self.cy - v) / self.focal_y_px

    def backproject(self, depth_m: np.ndarray, pose: Pose2D) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World x, y and height above the floor of every pixel (NaN where depth is invalid)."""
        h, w = depth_m.shape
        if (h, w) != (self.height_px, self.width_px):
            raise ValueError(f"depth image is {w}x{h}, camera is {self.width_px}x{self.height_px}")
        z = depth_m.astype(np.float64)
        valid = (z >= self.min_depth_m) & (z <= self.max_depth_m)
        z = np.where(valid, z, np.nan)
        u = np.arange(w, dtype=np.float64)[None, :]
        v = np.arange(h, dtype=np.float64)[:, None]
        left = (self.cx - u) * z / self.focal_px
        up = (self.cy - v) * z / self.focal_y_px
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x = pose.x_m + z * c - left * s
        y = pose.y_m + z * s + left * c
        height = self.height_m + up
        return x, y, height
