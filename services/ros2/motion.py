"""Discrete actions executed closed-loop on odometry: forward 0.25 m, turn 30 degrees (Habitat's action
set), as velocity commands within speed limits.

Pure: `ActionExecutor.command(pose, now_s)` gives the velocity to send now; the shell calls it at the
control rate with the latest odometry. Zero velocity whenever no action runs, when odometry is stale,
and when an action has taken longer than its timeout (the robot is blocked: given up, counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from shared.actions import Action
from shared.geometry import FORWARD_STEP_M, TURN_DEG, Pose2D

Outcome = Literal["done", "timed_out"]


@dataclass(frozen=True)
class MotionLimits:
    forward_step_m: float = FORWARD_STEP_M
    turn_deg: float = TURN_DEG
    max_linear_mps: float = 0.25
    max_angular_rps: float = 0.6
    min_linear_mps: float = 0.03  # below this a base may not move at all
    min_angular_rps: float = 0.1
    distance_tolerance_m: float = 0.015
    angle_tolerance_deg: float = 1.5
    gain_per_s: float = 3.0  # speed = gain x what is left, within [min, max]
    action_timeout_s: float = 6.0


@dataclass
class _Running:
    action: Action
    start: Pose2D
    started_s: float


def _angle_diff(a: float, b: float) -> float:
    return math.atan2(math.sin(a - b), math.cos(a - b))


def _speed(left: float, gain: float, low: float, high: float) -> float:
    return math.copysign(min(high, max(low, gain * abs(left))), left)


class ActionExecutor:
    """One action at a time; `command` returns (linear m/s, angular rad/s, outcome if it just ended)."""

    def __init__(self, limits: MotionLimits) -> None:
        self.limits = limits
        self.running: _Running | None = None

    @property
    def busy(self) -> bool:
        return self.running is not None

    def start(self, action: Action, pose: Pose2D, now_s: float) -> None:
        if action not in (Action.MOVE_FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT):
            raise ValueError(f"{action.name} is not a motion")
        self.running = _Running(action, pose, now_s)

    def cancel(self) -> None:
        self.running = None

    def command(self, pose: Pose2D, now_s: float) -> tuple[float, float, Outcome | None]:
        run, limits = self.running, self.limits
        if run is None:
            return 0.0, 0.0, None
        if now_s - run.started_s > limits.action_timeout_s:
            self.running = None
            return 0.0, 0.0, "timed_out"
        if run.action == Action.MOVE_FORWARD:
            # progress along the start heading, so a slight drift sideways does not stretch the step
            heading = (math.cos(run.start.yaw_rad), math.sin(run.start.yaw_rad))
            done_m = (pose.x_m - run.start.x_m) * heading[0] + (pose.y_m - run.start.y_m) * heading[1]
            left = limits.forward_step_m - done_m
            if left <= limits.distance_tolerance_m:
                self.running = None
                return 0.0, 0.0, "done"
            return _speed(left, limits.gain_per_s, limits.min_linear_mps, limits.max_linear_mps), 0.0, None
        sign = 1.0 if run.action == Action.TURN_LEFT else -1.0
        target = run.start.yaw_rad + sign * math.radians(limits.turn_deg)
        left = _angle_diff(target, pose.yaw_rad)
        if abs(left) <= math.radians(limits.angle_tolerance_deg):
            self.running = None
            return 0.0, 0.0, "done"
        return 0.0, _speed(left, limits.gain_per_s, limits.min_angular_rps, limits.max_angular_rps), None
