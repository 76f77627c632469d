"""Agent motion on a World: forward steps without sliding, collisions, turns."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.motion import step_pose
from services.sim.world import FLOOR_ID, WALL_ID, World, make_world
from shared.actions import Action
from shared.geometry import GridSpec, Pose2D

CELL_M = 0.05


def room_world(x_max_m: float = 4.0, y_max_m: float = 3.0) -> World:
    """Open floor on [0, x_max) x [0, y_max), walls outside; navigable keeps 0.18 m (+ half a cell) clear."""
    cols, rows = int(round(x_max_m / CELL_M)) + 2, int(round(y_max_m / CELL_M)) + 2
    grid = GridSpec(-CELL_M, -CELL_M, CELL_M, rows, cols)
    surface = np.full(grid.shape, WALL_ID, dtype=np.int32)
    surface[1:-1, 1:-1] = FLOOR_ID
    return make_world("room", grid, surface, {})


def test_forward_step_in_free_space_moves_a_full_step_along_the_heading():
    world = room_world()
    pose, collided = step_pose(world, Pose2D(1.0, 1.0, math.radians(30.0)), Action.MOVE_FORWARD)
    assert not collided
    assert pose.x_m == pytest.approx(1.0 + 0.25 * math.cos(math.radians(30.0)))
    assert pose.y_m == pytest.approx(1.0 + 0.25 * math.sin(math.radians(30.0)))
    assert pose.yaw_rad == pytest.approx(math.radians(30.0))


def test_forward_step_into_a_wall_stops_short_and_reports_a_collision():
    world = room_world()
    # The wall face is at x = 4.0; the agent's centre may not pass x = 4.0 - 0.2 (last navigable column).
    pose, collided = step_pose(world, Pose2D(3.65, 1.5, 0.0), Action.MOVE_FORWARD)
    assert collided
    assert 3.65 < pose.x_m < 3.65 + 0.25
    assert world.is_navigable_point(pose.x_m, pose.y_m)
    assert not world.is_navigable_point(pose.x_m + 0.025, pose.y_m)
    assert pose.y_m == 1.5
    again, collided_again = step_pose(world, pose, Action.MOVE_FORWARD)
    assert collided_again and again == pose


def test_forward_step_at_a_slant_into_a_wall_does_not_slide_along_it():
    world = room_world()
    start = Pose2D(3.7, 1.5, math.radians(20.0))
    pose, collided = step_pose(world, start, Action.MOVE_FORWARD)
    assert collided
    # Still on the heading's line: no motion component along the wall was added.
    travelled = math.hypot(pose.x_m - start.x_m, pose.y_m - start.y_m)
    assert travelled < 0.25
    assert pose.x_m - start.x_m == pytest.approx(travelled * math.cos(start.yaw_rad))
    assert pose.y_m - start.y_m == pytest.approx(travelled * math.sin(start.yaw_rad))


def test_turns_change_only_the_yaw_by_thirty_degrees():
    world = room_world()
    start = Pose2D(1.0, 1.0, 0.0)
    left, collided_left = step_pose(world, start, Action.TURN_LEFT)
    right, collided_right = step_pose(world, start, Action.TURN_RIGHT)
    assert (left.x_m, left.y_m) == (right.x_m, right.y_m) == (1.0, 1.0)
    assert left.yaw_rad == pytest.approx(math.radians(30.0))
    assert right.yaw_rad == pytest.approx(math.radians(-30.0))
    assert not collided_left and not collided_right


def test_yaw_wraps_into_minus_pi_to_pi():
    world = room_world()
    pose, _ = step_pose(world, Pose2D(1.0, 1.0, math.radians(170.0)), Action.TURN_LEFT)
    assert pose.yaw_rad == pytest.approx(math.radians(-160.0))
    pose, _ = step_pose(world, Pose2D(1.0, 1.0, math.radians(-170.0)), Action.TURN_RIGHT)
    assert pose.yaw_rad == pytest.approx(math.radians(160.0))
    for _ in range(12):
        pose, _ = step_pose(world, pose, Action.TURN_LEFT)
    assert pose.yaw_rad == pytest.approx(math.radians(160.0))


def test_stop_leaves_the_pose_unchanged():
    world = room_world()
    start = Pose2D(1.0, 1.0, 0.4)
    assert step_pose(world, start, Action.STOP) == (start, False)


def test_step_and_turn_sizes_are_parameters():
    world = room_world()
    pose, _ = step_pose(world, Pose2D(1.0, 1.0, 0.0), Action.MOVE_FORWARD, forward_step_m=0.5)
    assert pose.x_m == pytest.approx(1.5)
    pose, _ = step_pose(world, pose, Action.TURN_LEFT, turn_deg=90.0)
    assert pose.yaw_rad == pytest.approx(math.pi / 2)


def test_moving_off_the_grid_counts_as_blocked():
    grid = GridSpec(0.0, 0.0, CELL_M, 20, 20)
    surface = np.zeros(grid.shape, dtype=np.int32)
    world = make_world("open", grid, surface, {}, navigable=np.ones(grid.shape, dtype=bool))
    pose, collided = step_pose(world, Pose2D(0.9, 0.5, 0.0), Action.MOVE_FORWARD)
    assert collided and pose.x_m < 1.0
