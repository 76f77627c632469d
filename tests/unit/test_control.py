"""Path following, collision recovery and the goal approach (services/planner/control.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.control import (
    CollisionMonitor,
    ControlInputError,
    EmptyPathError,
    GoalApproach,
    HeadingEscape,
    next_action,
    path_bearing,
)
from services.planner.pathing import DistanceField, traversable_mask
from shared.actions import Action
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D, wrap_angle

CELL_M = 0.05
TURN_RAD = math.radians(30.0)
SPEC = GridSpec(0.0, 0.0, CELL_M, 100, 100)


def test_point_behind_left_turns_left():
    pose = Pose2D(2.0, 2.0, 0.0)
    assert next_action(pose, np.array([[1.0, 2.5]])) == Action.TURN_LEFT


def test_point_behind_right_turns_right():
    pose = Pose2D(2.0, 2.0, math.pi / 2)  # facing +y: +x is to the right
    assert next_action(pose, np.array([[2.5, 1.0]])) == Action.TURN_RIGHT


def test_aligned_or_nearly_aligned_target_moves_forward():
    pose = Pose2D(1.0, 1.0, math.radians(45.0))
    assert next_action(pose, np.array([[2.0, 2.0]])) == Action.MOVE_FORWARD
    off_10_deg = math.radians(55.0)
    assert next_action(pose, np.array([[1.0 + math.cos(off_10_deg), 1.0 + math.sin(off_10_deg)]])) \
        == Action.MOVE_FORWARD


def test_steers_toward_the_first_point_beyond_the_lookahead():
    pose = Pose2D(0.0, 0.0, 0.0)
    # A short stretch straight ahead, then the path bends 90 degrees to the left.
    path = np.array([[0.0, 0.0], [0.2, 0.0], [0.3, 0.0], [0.3, 0.6], [0.3, 1.5]])
    assert next_action(pose, path, lookahead_m=0.5) == Action.TURN_LEFT
    assert next_action(pose, path, lookahead_m=0.25) == Action.MOVE_FORWARD


def test_a_path_shorter_than_the_lookahead_steers_to_its_end():
    pose = Pose2D(0.0, 0.0, 0.0)
    assert next_action(pose, np.array([[0.1, 0.0], [0.1, -0.3]])) == Action.TURN_RIGHT


def test_turning_toward_any_target_never_reverses_direction():
    target = np.array([[5.0, 5.0]])
    for heading_deg in np.arange(-180.0, 180.0, 7.0):
        pose = Pose2D(5.0 - 2.0, 5.0, math.radians(heading_deg))
        turns = []
        for _ in range(10):
            action = next_action(pose, target)
            if action == Action.MOVE_FORWARD:
                break
            turns.append(action)
            delta = TURN_RAD if action == Action.TURN_LEFT else -TURN_RAD
            pose = Pose2D(pose.x_m, pose.y_m, wrap_angle(pose.yaw_rad + delta))
        assert action == Action.MOVE_FORWARD
        assert len(set(turns)) <= 1 and len(turns) <= 6


def test_empty_path_is_rejected_and_a_path_under_the_robot_turns_in_place():
    pose = Pose2D(1.0, 1.0, 0.0)
    with pytest.raises(EmptyPathError):
        next_action(pose, np.empty((0, 2)))
    assert next_action(pose, np.array([[1.02, 1.01]])) == Action.TURN_LEFT


def test_blocked_forward_step_marks_a_narrow_patch_just_ahead_that_widens_while_blocked():
    monitor = CollisionMonitor()
    prev = Pose2D(2.025, 2.025, 0.0)  # facing +x, at the centre of cell (40, 40)
    new = Pose2D(2.075, 2.025, 0.0)  # moved 5 cm of 25

    def rows_across(cells: np.ndarray) -> set[int]:
        return set(cells[:, 0].tolist())

    cells = monitor.observe(prev, Action.MOVE_FORWARD, new, SPEC)
    # Ahead: x from 2.075 + 0.18 = 2.255 to 2.405 -> cols 45..48; across: 0.15 m around y = 2.025 (row 40)
    assert set(cells[:, 1].tolist()) == {45, 46, 47, 48}
    first = rows_across(cells)
    assert 40 in first and len(first) in (3, 4)  # 0.15 m: three cells, four where an edge meets a cell border
    assert monitor.stuck_steps == 1
    second = rows_across(monitor.observe(new, Action.MOVE_FORWARD, new, SPEC))  # 0.25 m
    assert first < second and len(second) in (5, 6)
    third = rows_across(monitor.observe(new, Action.MOVE_FORWARD, new, SPEC))  # 0.35 m
    assert second < third and len(third) in (7, 8)
    # then capped at the robot's width: y 1.845..2.205, rows 36..44, the default patch
    for _ in range(3):
        assert rows_across(monitor.observe(new, Action.MOVE_FORWARD, new, SPEC)) == set(range(36, 45))
    assert monitor.stuck_steps == 6
    assert rows_across(monitor.patch_cells(new, SPEC)) == set(range(36, 45))


def test_collision_monitor_refuses_bad_sizes():
    with pytest.raises(ControlInputError):
        CollisionMonitor(patch_width_m=0.0)
    with pytest.raises(ControlInputError):
        CollisionMonitor(patch_growth_m=-0.1)


def test_full_step_and_turns_mark_nothing_and_stuck_steps_counts_consecutive_blocks():
    monitor = CollisionMonitor()
    pose = Pose2D(2.0, 2.0, 0.0)
    monitor.observe(pose, Action.MOVE_FORWARD, pose, SPEC)
    monitor.observe(pose, Action.MOVE_FORWARD, pose, SPEC)
    assert monitor.stuck_steps == 2
    turned = Pose2D(2.0, 2.0, TURN_RAD)
    assert monitor.observe(pose, Action.TURN_LEFT, turned, SPEC).shape == (0, 2)
    assert monitor.stuck_steps == 2
    moved = Pose2D(2.0 + 0.25 * math.cos(TURN_RAD), 2.0 + 0.25 * math.sin(TURN_RAD), TURN_RAD)
    assert monitor.observe(turned, Action.MOVE_FORWARD, moved, SPEC).shape == (0, 2)
    assert monitor.stuck_steps == 0


def test_collision_patch_off_the_grid_is_dropped():
    monitor = CollisionMonitor()
    pose = Pose2D(4.9, 2.0, 0.0)  # 0.1 m from the grid's east edge
    assert monitor.observe(pose, Action.MOVE_FORWARD, pose, SPEC).shape == (0, 2)


def test_should_stop_within_the_stop_distance_only():
    approach = GoalApproach(stop_distance_m=0.7)
    pose = Pose2D(1.0, 1.0, 0.0)
    assert approach.should_stop(pose, np.array([[5.0, 5.0], [1.69, 1.0]]))
    assert not approach.should_stop(pose, np.array([[1.71, 1.0]]))
    assert not approach.should_stop(pose, np.empty((0, 2)))


def open_field(occupancy: np.ndarray, agent_xy: tuple[float, float]) -> DistanceField:
    return DistanceField(traversable_mask(occupancy), SPEC, Pose2D(*agent_xy, 0.0))


def test_approach_target_is_reachable_within_the_stop_distance_and_nearest_the_agent():
    occupancy = np.full(SPEC.shape, FREE, dtype=np.uint8)
    field = open_field(occupancy, (1.025, 2.025))
    goal = np.array([[4.025, 2.025]])
    approach = GoalApproach()
    cell = approach.approach_target(field, SPEC, goal)
    assert cell is not None
    x, y = SPEC.cell_to_world(*cell)
    assert approach.should_stop(Pose2D(float(x), float(y), 0.0), goal)
    assert np.isfinite(field.distance_at(*cell))
    # Straight toward the goal, the first cell whose whole area is within 0.7 m of it: the cell
    # centred at x = 3.375 (0.65 m from the goal; at x = 3.325 a corner would be 0.73 m away).
    assert cell == (40, 67)
    assert float(field.distance_at(*cell)) == pytest.approx(47 * CELL_M)


def test_approach_target_reaches_the_edge_of_a_large_goal_object():
    occupancy = np.full(SPEC.shape, FREE, dtype=np.uint8)
    occupancy[30:51, 60:81] = OCCUPIED  # a 1 m table; its centre is 0.5 m inside it
    field = open_field(occupancy, (1.025, 2.025))
    rows, cols = np.nonzero(occupancy == OCCUPIED)
    table_points = np.stack(SPEC.cell_to_world(rows, cols), axis=1)
    approach = GoalApproach()
    cell = approach.approach_target(field, SPEC, table_points)
    assert cell is not None
    assert traversable_mask(occupancy)[cell]
    x, y = SPEC.cell_to_world(*cell)
    assert approach.should_stop(Pose2D(float(x), float(y), 0.0), table_points)
    assert approach.approach_target(field, SPEC, np.array([[3.525, 2.025]])) is None  # centre only


def test_approach_target_behind_walls_is_none():
    occupancy = np.full(SPEC.shape, FREE, dtype=np.uint8)
    occupancy[60:90, 60] = OCCUPIED
    occupancy[60:90, 89] = OCCUPIED
    occupancy[60, 60:90] = OCCUPIED
    occupancy[89, 60:90] = OCCUPIED
    field = open_field(occupancy, (1.025, 1.025))
    assert GoalApproach().approach_target(field, SPEC, np.array([[3.75, 3.75]])) is None
    assert GoalApproach().approach_target(field, SPEC, np.empty((0, 2))) is None


# ------------------------------------------------------------------------------------------ heading escape


def _east_wall_world():
    """Open floor on [0, 3) x [0, 3) m inside walls; the sim's motion decides what a step does."""
    from services.sim.world import FLOOR_ID, WALL_ID, make_world

    grid = GridSpec(-CELL_M, -CELL_M, CELL_M, 62, 62)
    surface = np.full(grid.shape, WALL_ID, dtype=np.int32)
    surface[1:-1, 1:-1] = FLOOR_ID
    return make_world("room", grid, surface, {})


def _escape_run(world, pose: Pose2D, desired: float, max_actions: int = 100):
    """Drive a HeadingEscape with the simulator's motion until a step moves the robot 0.2 m or it gives up."""
    from services.sim.motion import step_pose

    escape, tried = HeadingEscape(), []
    for _ in range(max_actions):
        action = escape.action(pose, desired)
        if action is None:
            return None, tried
        new_pose, _ = step_pose(world, pose, action)
        if action == Action.MOVE_FORWARD:
            tried.append(round(math.degrees(pose.yaw_rad)))
            if pose.distance_to(new_pose) >= 0.2:
                return new_pose, tried
            escape.note_blocked(new_pose)
        pose = new_pose
    raise AssertionError(f"no way out and no giving up in {max_actions} actions: tried {tried}")


def test_escape_steps_out_along_the_free_heading_nearest_to_the_way_ahead():
    world = _east_wall_world()
    # at the last column the sim lets the robot's centre reach, facing the east wall, the path leading east
    x_m = max(x for x in np.arange(2.5, 3.0, 0.005) if world.is_navigable_point(x, 1.5))
    moved, tried = _escape_run(world, Pose2D(float(x_m), 1.5, 0.0), desired=0.0)
    assert moved is not None
    # east and the headings near it are tried first, each once, left before right on ties, until north moves
    assert tried[0] == 0 and len(tried) == len(set(tried))
    assert tried[-1] == 90 and set(tried[:-1]) <= {0, 30, -30, 60, -60}
    assert tried == [0, 30, -30, 60, -60, 90]
    assert moved.y_m == pytest.approx(1.75, abs=1e-6) and moved.x_m == pytest.approx(x_m, abs=1e-6)


def test_escape_prefers_the_heading_toward_the_desired_direction_over_the_current_one():
    escape = HeadingEscape()
    pose = Pose2D(1.0, 1.0, 0.0)
    assert escape.action(pose, math.radians(50.0)) == Action.TURN_LEFT  # 60 deg is nearest to 50
    assert escape.action(pose, math.radians(-100.0)) == Action.TURN_RIGHT
    assert escape.action(pose, None) == Action.MOVE_FORWARD  # no way ahead known: the current heading first
    escape.note_blocked(pose)
    assert escape.action(pose, 0.0) == Action.TURN_LEFT  # east is blocked here; +30 and -30 tie, left first
    # a step that moved the robot starts a new spot, where nothing is blocked yet
    assert escape.action(Pose2D(1.2, 1.0, 0.0), 0.0) == Action.MOVE_FORWARD


def test_a_wedged_robot_gives_up_after_trying_every_heading_once():
    world = _east_wall_world()
    from services.sim.world import WALL_ID, make_world

    surface = world.surface.copy()
    surface[:, :] = WALL_ID
    surface[26:35, 26:35] = 0  # a pocket where only the middle cell is navigable
    pocket = make_world("pocket", world.grid, surface, {})
    assert pocket.navigable.sum() == 1
    row, col = np.argwhere(pocket.navigable)[0]
    x_m, y_m = pocket.grid.cell_to_world(row, col)
    moved, tried = _escape_run(pocket, Pose2D(float(x_m), float(y_m), 0.3), desired=0.3)
    assert moved is None
    assert len(tried) == 12 and len(set(tried)) == 12


def test_path_bearing_aims_beyond_the_lookahead_and_is_none_under_the_robot():
    pose = Pose2D(0.0, 0.0, 0.0)
    path = np.array([[0.1, 0.0], [0.3, 0.3], [1.0, 1.0]])
    assert path_bearing(pose, path, lookahead_m=0.5) == pytest.approx(math.radians(45.0))
    assert path_bearing(pose, np.array([[0.05, 0.0]]), lookahead_m=0.5) is None
