"""The distance fields of one step, and the paths the robot follows on them.

A field is built on the occupancy window of the step's grid message, inflated by the robot's radius
and a margin (or, tight, by less) with the collision patches of blocked steps added as obstacles
(pathing.py). A step builds at most two, each on first use.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.planner.control import next_action, path_bearing
from services.planner.pathing import DistanceField, PathingError, traversable_mask
from shared.actions import Action
from shared.geometry import UNKNOWN, GridSpec, Pose2D
from shared.messages import MapGrid


@dataclass(frozen=True)
class Inflation:
    """How obstacles grow into the robot's map: its radius, a safety margin, and the path cost near them."""

    robot_radius_m: float
    margin_m: float
    clearance_weight: float
    clearance_band_m: float


def window_spec(grid: MapGrid, full_spec: GridSpec) -> GridSpec:
    """The placement of the grid message's occupancy window in the world."""
    return full_spec.window(grid.window_row, grid.window_col, *grid.occupancy.shape)


def distance_field(window: np.ndarray, spec: GridSpec, pose: Pose2D, window_origin: tuple[int, int],
                   collision_cells: set[tuple[int, int]], inflation: Inflation, *, tight: bool = False
                   ) -> DistanceField:
    """Geodesic distances from the robot over the inflated window, collision patches (full-grid cells)
    included; raises PathingError when there is no field (the robot off the window, walled in).

    tight: inflate by the robot's radius less half a cell and no margin (a wall cell's centre lies up to
    half a cell behind the wall's face), so a gap the robot's body fits through stays open, to within a
    cell."""
    r0, c0 = window_origin
    extra = np.array([(r - r0, c - c0) for r, c in collision_cells], dtype=np.int64).reshape(-1, 2)
    radius_m, margin_m = (inflation.robot_radius_m - spec.cell_m / 2, 0.0) if tight else \
        (inflation.robot_radius_m, inflation.margin_m)
    traversable = traversable_mask(window, extra, spec.cell_m, max(0.0, radius_m), margin_m)
    return DistanceField(traversable, spec, pose, known=window != UNKNOWN,
                         clearance_weight=inflation.clearance_weight, clearance_band_m=inflation.clearance_band_m)


class FieldCache:
    """The step's two distance fields (inflated, tight), each built on first use; None where building failed
    (the messages are kept in errors).

    The tight field is the fallback for narrow doorways and for a robot that has come closer to a wall than
    the margin allows, where the full inflation closes the way. collision_cells is the episode's own set:
    forget_patches empties it."""

    def __init__(self, grid: MapGrid, full_spec: GridSpec, pose: Pose2D, collision_cells: set[tuple[int, int]],
                 inflation: Inflation) -> None:
        self.window = grid.occupancy
        self.origin = (grid.window_row, grid.window_col)
        self.spec = window_spec(grid, full_spec)
        self.pose, self.collision_cells, self.inflation = pose, collision_cells, inflation
        self.fields: dict[bool, DistanceField | None] = {}
        self.errors: list[str] = []
        self.patches_forgotten = 0

    def get(self, tight: bool) -> DistanceField | None:
        if tight not in self.fields:
            try:
                self.fields[tight] = distance_field(self.window, self.spec, self.pose, self.origin,
                                                    self.collision_cells, self.inflation, tight=tight)
            except PathingError as exc:
                self.errors.append(str(exc))
                self.fields[tight] = None
        return self.fields[tight]

    def none_open(self) -> bool:
        return self.get(False) is None and self.get(True) is None

    def forget_patches(self) -> None:
        """Drop the collision patches, and the fields built with them."""
        self.collision_cells.clear()
        self.patches_forgotten += 1
        self.fields.clear()


def follow(field: DistanceField, spec: GridSpec, pose: Pose2D, target: tuple[int, int], lookahead_m: float,
           turn_threshold_deg: float) -> Action:
    """The action along the field's path to target (control.next_action)."""
    path = field.path_to(int(target[0]), int(target[1]))
    xs, ys = spec.cell_to_world(path[:, 0], path[:, 1])
    return next_action(pose, np.stack([xs, ys], axis=1), lookahead_m, turn_threshold_deg)


def desired_yaw(last_target: tuple[float, float] | None, field_of: Callable[[bool], DistanceField | None],
                spec: GridSpec, pose: Pose2D, lookahead_m: float, straight: bool = False) -> float | None:
    """Where the path to the last target leads from here (straight at it if no field reaches it); None
    without a target. field_of(tight) gives the inflated or the tight field.

    straight: the bearing to the target itself. Near the goal the path replanned round a fresh
    collision patch is the detour the escape is there to avoid."""
    if last_target is None:
        return None
    x_m, y_m = last_target
    if straight:
        return math.atan2(y_m - pose.y_m, x_m - pose.x_m)
    row, col = spec.world_to_cell(x_m, y_m)
    for tight in (False, True):
        field = field_of(tight)
        if field is not None and np.isfinite(field.distance_at(int(row), int(col))):
            path = field.path_to(int(row), int(col))
            xs, ys = spec.cell_to_world(path[:, 0], path[:, 1])
            return path_bearing(pose, np.stack([xs, ys], axis=1), lookahead_m)
    return math.atan2(y_m - pose.y_m, x_m - pose.x_m)


def target_xy(spec: GridSpec, cell: tuple[int, int]) -> dict[str, float]:
    x, y = spec.cell_to_world(cell[0], cell[1])
    return {"target_x_m": float(x), "target_y_m": float(y)}
