"""Agent motion of the Habitat ObjectNav action set on a World (docs/simulator.md, "Actions and motion").

MOVE_FORWARD advances along the heading in small sub-steps and stops at the last sub-step whose position is
navigable, without sliding along walls (Habitat with sliding off): an agent that walks into a wall stays
just short of it and reports a collision. Turns change the yaw only; STOP leaves the pose unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from services.sim.world import World
from shared.actions import Action
from shared.geometry import FORWARD_STEP_M, TURN_DEG, Pose2D, wrap_angle

# Half a 5 cm cell: the navigable mask cannot be crossed between two sub-steps.
MOTION_SUBSTEP_M = 0.025


def step_pose(world: World, pose: Pose2D, action: Action, forward_step_m: float = FORWARD_STEP_M,
              turn_deg: float = TURN_DEG, substep_m: float = MOTION_SUBSTEP_M) -> tuple[Pose2D, bool]:
    """Apply one action; returns the new pose and whether a forward step was cut short by an obstacle."""
    action = Action(action)
    if action == Action.STOP:
        return pose, False
    if action == Action.TURN_LEFT:
        return Pose2D(pose.x_m, pose.y_m, wrap_angle(pose.yaw_rad + math.radians(turn_deg))), False
    if action == Action.TURN_RIGHT:
        return Pose2D(pose.x_m, pose.y_m, wrap_angle(pose.yaw_rad - math.radians(turn_deg))), False
    if forward_step_m <= 0.0 or substep_m <= 0.0:
        raise ValueError(f"forward_step_m and substep_m must be positive, got {forward_step_m}, {substep_m}")
    n_substeps = max(1, int(math.ceil(forward_step_m / substep_m - 1e-9)))
    fractions = np.arange(1, n_substeps + 1, dtype=np.float64) / n_substeps
    dx, dy = pose.forward()
    xs = pose.x_m + fractions * forward_step_m * dx
    ys = pose.y_m + fractions * forward_step_m * dy
    rows, cols = world.grid.world_to_cell(xs, ys)
    inside = world.grid.contains(rows, cols)
    free = np.zeros(n_substeps, dtype=bool)
    free[inside] = world.navigable[rows[inside], cols[inside]]
    if free.all():
        return Pose2D(float(xs[-1]), float(ys[-1]), pose.yaw_rad), False
    n_free = int(np.argmin(free))  # sub-steps completed before the first blocked one
    if n_free == 0:
        return pose, True
    return Pose2D(float(xs[n_free - 1]), float(ys[n_free - 1]), pose.yaw_rad), True
