"""Discrete actions closed-loop on odometry (services/ros2/motion.py) and camera/odometry synchronisation by
stamp (services/ros2/sync.py), on a simulated base that does what it is told, with noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.ros2.motion import ActionExecutor, MotionLimits
from services.ros2.sync import StampSync
from shared.actions import Action
from shared.geometry import Pose2D

LIMITS = MotionLimits()


def _drive(action: Action, noise: float = 0.0, slip: float = 1.0, dt: float = 0.05, seed: int = 0):
    """Run one action on a base integrating the commands (speed scaled by `slip`, noisy); returns the end pose,
    the outcome, the time it took and the largest speeds commanded."""
    rng = np.random.default_rng(seed)
    executor = ActionExecutor(LIMITS)
    pose, now = Pose2D(1.0, 2.0, 0.3), 0.0
    executor.start(action, pose, now)
    top = [0.0, 0.0]
    while True:
        linear, angular, outcome = executor.command(pose, now)
        if outcome is not None:
            return pose, outcome, now, top
        top = [max(top[0], abs(linear)), max(top[1], abs(angular))]
        linear *= slip * (1 + noise * rng.standard_normal())
        angular *= slip * (1 + noise * rng.standard_normal())
        yaw = pose.yaw_rad + angular * dt
        pose = Pose2D(pose.x_m + linear * dt * math.cos(yaw), pose.y_m + linear * dt * math.sin(yaw), yaw)
        now += dt


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_a_forward_step_ends_a_quarter_metre_ahead_within_the_speed_limit(noise):
    pose, outcome, took_s, top = _drive(Action.MOVE_FORWARD, noise=noise)
    assert outcome == "done" and took_s < 3.0
    travelled = math.hypot(pose.x_m - 1.0, pose.y_m - 2.0)
    assert travelled == pytest.approx(0.25, abs=LIMITS.distance_tolerance_m + 0.01)
    assert top[0] <= LIMITS.max_linear_mps and top[1] == 0.0


@pytest.mark.parametrize("action, sign", [(Action.TURN_LEFT, 1), (Action.TURN_RIGHT, -1)])
def test_a_turn_ends_thirty_degrees_round_within_the_speed_limit(action, sign):
    pose, outcome, _, top = _drive(action, noise=0.1)
    assert outcome == "done"
    assert math.degrees(pose.yaw_rad - 0.3) == pytest.approx(sign * 30, abs=LIMITS.angle_tolerance_deg + 0.5)
    assert (pose.x_m, pose.y_m) == (1.0, 2.0) and top[1] <= LIMITS.max_angular_rps and top[0] == 0.0


def test_a_blocked_base_gives_the_step_up_after_the_timeout_with_zero_velocity():
    pose, outcome, took_s, _ = _drive(Action.MOVE_FORWARD, slip=0.0)
    assert outcome == "timed_out" and took_s == pytest.approx(LIMITS.action_timeout_s, abs=0.1)
    assert pose == Pose2D(1.0, 2.0, 0.3)


def test_an_idle_or_cancelled_executor_commands_zero_and_stop_is_not_a_motion():
    executor = ActionExecutor(LIMITS)
    assert executor.command(Pose2D(0, 0, 0), 0.0) == (0.0, 0.0, None)
    executor.start(Action.TURN_LEFT, Pose2D(0, 0, 0), 0.0)
    executor.cancel()
    assert not executor.busy and executor.command(Pose2D(0, 0, 0), 0.1) == (0.0, 0.0, None)
    with pytest.raises(ValueError, match="STOP"):
        executor.start(Action.STOP, Pose2D(0, 0, 0), 0.0)


def test_colour_and_depth_pair_by_stamp_with_the_pose_interpolated_from_odometry():
    sync = StampSync(slop_s=0.02)
    for k in range(11):  # 50 Hz odometry driving along x at 1 m/s
        sync.odom.add(10.0 + 0.02 * k, Pose2D(0.02 * k, 0.0, 0.0))
    sync.rgb.add(10.05, np.zeros((2, 2, 3), np.uint8))
    sync.depth.add(10.04, np.ones((2, 2), np.float32))  # 10 ms apart: within the slop
    frame = sync.pop_frame()
    assert frame is not None and frame.stamp_s == 10.05 and frame.pose.x_m == pytest.approx(0.05)
    assert sync.pop_frame() is None  # each image makes one frame


def test_no_frame_from_images_older_than_asked_or_not_covered_by_odometry():
    sync = StampSync(slop_s=0.02)
    sync.odom.add(10.0, Pose2D(0, 0, 0))
    sync.rgb.add(10.0, np.zeros((2, 2, 3), np.uint8))
    sync.depth.add(10.0, np.ones((2, 2), np.float32))
    assert sync.pop_frame(not_before_s=10.1) is None  # taken before the motion had ended
    sync.rgb.add(11.0, np.zeros((2, 2, 3), np.uint8))
    sync.depth.add(11.0, np.ones((2, 2), np.float32))
    assert sync.pop_frame(not_before_s=10.1) is None  # no odometry near 11.0
    sync.odom.add(11.01, Pose2D(1.0, 0, 0))
    assert sync.pop_frame(not_before_s=10.1).pose == Pose2D(1.0, 0, 0)
