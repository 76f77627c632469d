"""Low-level control: path following, collision recovery and the goal approach (docs/method.md,
"Goal approach", "Collision recovery").

The paper's goTo(subgoal) on a geometric map (after SemExp): follow the planned path with the
discrete Habitat actions (MOVE_FORWARD 0.25 m, TURN_LEFT / TURN_RIGHT 30 deg), mark the cells ahead
as obstacles when a forward step is blocked, and, once the goal category is in the map, walk to
it and STOP when close.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from services.planner.pathing import DistanceField, disc_kernel
from shared.actions import Action
from shared.geometry import ROBOT_RADIUS_M, GridSpec, Pose2D, wrap_angle

LOOKAHEAD_M = 0.5  # two forward steps: smooths the 8-connected cell staircase
TURN_THRESHOLD_DEG = 15.0  # half the 30 deg turn: see next_action
REACHED_M = 0.1  # a path end closer than this gives no usable heading
MIN_PROGRESS_M = 0.2  # a 0.25 m forward step that moved less collided
COLLISION_PATCH_DEPTH_M = 0.15  # SemExp marks a few cells just ahead of the robot
# The first block marks a narrow patch straight ahead, each further block in a row a wider one, up to the
# robot's width: a robot-wide patch inflated by the robot's radius is about 0.8 m wide, which closes a
# doorway after one brush against its jamb.
COLLISION_PATCH_WIDTH_M = 0.15
COLLISION_PATCH_GROWTH_M = 0.1
STOP_DISTANCE_M = 0.7  # under the 1.0 m success radius, leaving room for map error


class ControlInputError(ValueError):
    """Input to the control core that does not fit its contract."""


class EmptyPathError(ControlInputError):
    """next_action was given a path without points."""


def next_action(pose: Pose2D, path_xy: np.ndarray, lookahead_m: float = LOOKAHEAD_M,
                turn_threshold_deg: float = TURN_THRESHOLD_DEG, reached_m: float = REACHED_M) -> Action:
    """The discrete action that follows path_xy [K, 2] (world metres, from the agent to the subgoal).

    Steers toward the first path point at least lookahead_m from the agent (or the last point):
    turn toward it while the heading error exceeds turn_threshold_deg, else MOVE_FORWARD. With
    30 deg turns and a 15 deg threshold this cannot oscillate: a turn changes the error by 30 deg
    toward zero, so an error above 30 deg shrinks by 30 and one in (15, 30] lands in (-15, 0],
    inside the dead band, where the next action is MOVE_FORWARD; no turn overshoots past -15 deg.
    (A threshold under 15 deg could flip the sign and turn back.) An error of exactly 180 deg
    turns right. If every point is within reached_m (the subgoal is under the robot), there is no
    heading to follow: TURN_LEFT, which cannot collide and shows the robot its surroundings.
    Never returns STOP: stopping is the goal approach's decision (GoalApproach.should_stop).
    """
    bearing = path_bearing(pose, path_xy, lookahead_m, reached_m)
    if bearing is None:
        return Action.TURN_LEFT
    error_rad = wrap_angle(bearing - pose.yaw_rad)  # positive: target to the left (CCW)
    if abs(error_rad) <= math.radians(turn_threshold_deg):
        return Action.MOVE_FORWARD
    return Action.TURN_LEFT if error_rad > 0.0 else Action.TURN_RIGHT


def path_bearing(pose: Pose2D, path_xy: np.ndarray, lookahead_m: float = LOOKAHEAD_M,
                 reached_m: float = REACHED_M) -> float | None:
    """World bearing (rad) from the agent to the first path point at least lookahead_m away (or the last
    point); None when every point is within reached_m."""
    points = np.asarray(path_xy, dtype=np.float64)
    if points.size == 0:
        raise EmptyPathError("a path needs at least one point")
    if points.ndim != 2 or points.shape[1] != 2:
        raise ControlInputError(f"path must be [K, 2] world metres, got shape {points.shape}")
    gap = np.hypot(points[:, 0] - pose.x_m, points[:, 1] - pose.y_m)
    far = np.flatnonzero(gap >= lookahead_m)
    aim = int(far[0]) if far.size else len(points) - 1
    if gap[aim] < reached_m:
        return None
    return math.atan2(points[aim, 1] - pose.y_m, points[aim, 0] - pose.x_m)


@dataclass
class HeadingEscape:
    """A way out of a spot where forward steps keep being blocked although the map shows the way open.

    Sliding is off and headings come in 30 deg turns from a random start heading, so a doorway met off its
    axis, or a corner the map draws a cell too far, can shut the heading the path asks for while another
    one leads on. The escape tries the headings of this spot in order of their angle to the path's
    direction, skipping those already blocked here, by turning to one and stepping forward; the spot is
    the pose of the last blocked step, and a step that moves the robot starts a new spot. None when every
    heading is blocked here: the robot is wedged and the caller falls back to its recovery.
    """

    turn_deg: float = 30.0
    same_spot_m: float = 0.05
    spot: tuple[float, float] | None = dataclasses.field(default=None, init=False)
    blocked_yaws: list[float] = dataclasses.field(default_factory=list, init=False)

    def _move_to(self, pose: Pose2D) -> None:
        """Start a new spot, with nothing blocked yet, if pose has left the current one."""
        if self.spot is None or math.hypot(pose.x_m - self.spot[0], pose.y_m - self.spot[1]) > self.same_spot_m:
            self.spot, self.blocked_yaws = (pose.x_m, pose.y_m), []

    def note_blocked(self, pose: Pose2D) -> None:
        """A forward step ending at pose (its yaw the step's heading) moved too little."""
        self._move_to(pose)
        self.blocked_yaws.append(pose.yaw_rad)

    def action(self, pose: Pose2D, desired_yaw: float | None) -> Action | None:
        """The next action of the escape at pose, toward desired_yaw (the robot's heading if None)."""
        self._move_to(pose)
        step = math.radians(self.turn_deg)
        turns = int(round(2 * math.pi / step))
        desired = pose.yaw_rad if desired_yaw is None else desired_yaw
        # offsets in turns from the current heading, nearest to the desired heading first; of two as near,
        # the one left of it (a property of the heading, not of the current one, so the choice holds while
        # the robot turns to it)
        def order(k: int) -> tuple[float, bool]:
            off = wrap_angle(pose.yaw_rad + k * step - desired)
            return round(abs(off), 6), off < 0

        offsets = sorted(range(-(turns // 2) + 1, turns // 2 + 1), key=order)
        for k in offsets:
            yaw = pose.yaw_rad + k * step
            if any(abs(wrap_angle(yaw - b)) < step / 2 for b in self.blocked_yaws):
                continue
            if k == 0:
                return Action.MOVE_FORWARD
            return Action.TURN_LEFT if k > 0 else Action.TURN_RIGHT
        return None

    def reset(self) -> None:
        self.spot, self.blocked_yaws = None, []


@dataclass
class CollisionMonitor:
    """SemExp-style collision recovery (docs/method.md, "Collision recovery"): blocked forward steps become obstacles.

    A MOVE_FORWARD that moved less than min_progress_m (0.2 m of the 0.25 m step, as SemExp) hit
    something the map does not show. observe() returns the cells of a patch patch_depth_m deep just
    ahead of the robot's front edge at its new pose: the obstacle lies there, since the robot stopped
    against it. The patch is patch_width_m wide on the first block and patch_growth_m wider on each
    consecutive one, up to the robot's width (2 x robot_radius_m). stuck_steps counts consecutive
    blocked forward steps (turns leave it unchanged, a forward step that moved resets it) so the
    planner can try an escape manoeuvre. Cells are those of spec; off-grid cells are dropped.
    """

    min_progress_m: float = MIN_PROGRESS_M
    robot_radius_m: float = ROBOT_RADIUS_M
    patch_depth_m: float = COLLISION_PATCH_DEPTH_M
    patch_width_m: float = COLLISION_PATCH_WIDTH_M
    patch_growth_m: float = COLLISION_PATCH_GROWTH_M
    stuck_steps: int = dataclasses.field(default=0, init=False)
    last_blocked: bool = dataclasses.field(default=False, init=False)  # the step just observed was blocked

    def __post_init__(self) -> None:
        if min(self.min_progress_m, self.robot_radius_m, self.patch_depth_m, self.patch_width_m) <= 0.0:
            raise ControlInputError("min_progress_m, robot_radius_m, patch_depth_m and patch_width_m must be positive")
        if self.patch_growth_m < 0.0:
            raise ControlInputError("patch_growth_m must not be negative")

    def observe(self, prev_pose: Pose2D, action: Action, new_pose: Pose2D, spec: GridSpec) -> np.ndarray:
        """int64 cells [K, 2] to mark as obstacles after this step (empty if it was not blocked)."""
        self.last_blocked = False
        if action != Action.MOVE_FORWARD:
            return np.empty((0, 2), dtype=np.int64)
        if prev_pose.distance_to(new_pose) >= self.min_progress_m:
            self.stuck_steps = 0
            return np.empty((0, 2), dtype=np.int64)
        self.stuck_steps += 1
        self.last_blocked = True
        width_m = min(2.0 * self.robot_radius_m, self.patch_width_m + self.patch_growth_m * (self.stuck_steps - 1))
        return self.patch_cells(new_pose, spec, width_m)

    def patch_cells(self, pose: Pose2D, spec: GridSpec, width_m: float | None = None) -> np.ndarray:
        """Cells of a patch width_m wide (default: the robot's width) just ahead of the front edge of a robot
        at pose."""
        half_m = self.robot_radius_m if width_m is None else width_m / 2.0
        sample_m = spec.cell_m / 2.0  # samples closer than a cell: every cell the patch covers gets one
        ahead = _samples(self.robot_radius_m, self.robot_radius_m + self.patch_depth_m, sample_m)
        side = _samples(-half_m, half_m, sample_m)
        ahead, side = np.meshgrid(ahead, side, indexing="ij")
        cos_yaw, sin_yaw = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x = pose.x_m + ahead * cos_yaw - side * sin_yaw
        y = pose.y_m + ahead * sin_yaw + side * cos_yaw
        rows, cols = spec.world_to_cell(x.ravel(), y.ravel())
        inside = spec.contains(rows, cols)
        cells = np.stack([rows[inside], cols[inside]], axis=1)
        return np.unique(cells, axis=0) if len(cells) else cells.reshape(0, 2)

    def reset(self) -> None:
        """Forget the stuck count (new episode)."""
        self.stuck_steps = 0
        self.last_blocked = False


@dataclass(frozen=True)
class GoalApproach:
    """The last phase of "Instantiating LFG": the goal is in the semantic map, go to it and STOP.

    goal_points_xy [G, 2] are world points of the goal object; pass every observed point of it
    (for example its semantic-map cells), not only a centre: the centre of a bed or table is
    inside it, while its edge can be approached. stop_distance_m stays under the 1.0 m success
    radius (docs/simulator.md, "The success rule") to absorb map and pose error.
    """

    stop_distance_m: float = STOP_DISTANCE_M

    def should_stop(self, pose: Pose2D, goal_points_xy: np.ndarray) -> bool:
        """True when the nearest goal point is within stop_distance_m (straight line) of the agent."""
        points = _points(goal_points_xy)
        if len(points) == 0:
            return False
        gap = np.hypot(points[:, 0] - pose.x_m, points[:, 1] - pose.y_m)
        return bool(gap.min() <= self.stop_distance_m)

    def approach_target(self, field: DistanceField, spec: GridSpec, goal_points_xy: np.ndarray
                        ) -> tuple[int, int] | None:
        """The reachable cell nearest the agent (geodesic) from which should_stop holds.

        Candidates are cells whose whole area lies within stop_distance_m of a goal point (centre
        within stop_distance_m - half a cell diagonal), so the agent anywhere in the cell may stop.
        None if no candidate is reachable. Ties go to the first cell in row-major order. Goal
        points off the grid are ignored.
        """
        points = _points(goal_points_xy)
        if len(points) == 0:
            return None
        radius_m = self.stop_distance_m - spec.cell_m * math.sqrt(0.5)
        if radius_m <= 0.0:
            raise ControlInputError(f"stop distance {self.stop_distance_m} m is under half a cell diagonal")
        # Window around the goal points; a dilated mask of their cells preselects candidates
        # (a superset: a point lies within half a cell diagonal of its cell's centre), then
        # point-to-cell-centre distances decide exactly.
        reach = int(math.ceil(radius_m / spec.cell_m)) + 1
        rows, cols = spec.world_to_cell(points[:, 0], points[:, 1])
        row0, row1 = max(0, int(rows.min()) - reach), min(spec.rows, int(rows.max()) + reach + 1)
        col0, col1 = max(0, int(cols.min()) - reach), min(spec.cols, int(cols.max()) + reach + 1)
        if row0 >= row1 or col0 >= col1:
            return None
        goal_mask = np.zeros((row1 - row0, col1 - col0), dtype=np.uint8)
        inside = (rows >= row0) & (rows < row1) & (cols >= col0) & (cols < col1)
        goal_mask[rows[inside] - row0, cols[inside] - col0] = 1
        near_mask = cv2.dilate(goal_mask, disc_kernel(radius_m / spec.cell_m + 1.0)).astype(bool)
        cand_rows, cand_cols = np.nonzero(near_mask)
        if cand_rows.size == 0:
            return None  # every goal point is off the grid
        cand_rows, cand_cols = cand_rows + row0, cand_cols + col0
        dist_m = field.distance_at(cand_rows, cand_cols)
        x, y = spec.cell_to_world(cand_rows, cand_cols)
        gap_m, _ = cKDTree(points).query(np.stack([x, y], axis=1), k=1)
        dist_m = np.where(gap_m <= radius_m, dist_m, np.inf)
        if not np.isfinite(dist_m).any():
            return None
        best = int(np.argmin(dist_m))  # np.nonzero is row-major: first cell wins ties
        return int(cand_rows[best]), int(cand_cols[best])


def _points(goal_points_xy: np.ndarray) -> np.ndarray:
    points = np.asarray(goal_points_xy, dtype=np.float64)
    if points.size == 0:
        return points.reshape(0, 2)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ControlInputError(f"goal points must be [G, 2] world metres, got shape {points.shape}")
    return points


def _samples(start_m: float, stop_m: float, max_step_m: float) -> np.ndarray:
    """Evenly spaced samples from start to stop, both included, at most max_step_m apart."""
    return np.linspace(start_m, stop_m, int(math.ceil((stop_m - start_m) / max_step_m)) + 1)
