"""A robot stops when its planner dies and goes on when it comes back (issue: in realtime a killed planner
left the episode running with frames at 10 Hz for over a minute). The sim holds still and says it is halted;
through the ROS 2 bridge the CDR robot receives zero velocity once the motion in flight has ended, at the
control rate, and a planner started again drives the episode on."""

from __future__ import annotations

import time

import pytest

from lab.episode_client import start_episode
from lab.ros2_robot import CdrRobot
from lab.stack import ROBOT_SERVICES, Stack
from shared.bus import open_session
from shared.geometry import Pose2D

from .probes import state
from .test_ros2_bridge import BRIDGE_ENV, _episode, _wait_for_inputs

pytestmark = pytest.mark.integration

ACTION_TIMEOUT_S = 1.0


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(what)


def _kill(stack: Stack, service: str) -> float:
    process = stack.processes.pop(service)
    process.kill()
    process.wait(timeout=10)
    return time.monotonic()


@pytest.mark.timeout(300)
def test_the_realtime_sim_holds_still_without_a_planner_and_goes_on_with_a_new_one(tmp_path):
    env = {"LFG_SIM_MODE": "realtime", "LFG_SIM_ACTION_TIMEOUT_S": str(ACTION_TIMEOUT_S)}
    with Stack.on_free_ports("safe-sim", log_dir=tmp_path, env=env) as stack:
        stack.ensure(ROBOT_SERVICES, timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        start_episode(session, stack.robot_id, world="procedural", seed=3, max_steps=400)
        _wait(lambda: state(stack, "sim")["episode"].get("step", 0) >= 10, 60, "the episode did not start")
        killed = _kill(stack, "planner")
        time.sleep(ACTION_TIMEOUT_S + 0.5)
        held = state(stack, "sim")["episode"]
        time.sleep(2.0)
        still = state(stack, "sim")["episode"]
        stack.start_service("planner")
        _wait(lambda: state(stack, "sim")["episode"].get("step", 0) >= still["step"] + 5 or
              not state(stack, "sim")["episode"]["running"], 60, "the episode did not go on with a new planner")
        print(f"\nsim: planner killed at step {held['step']}; {time.monotonic() - killed:.1f} s later the robot had "
              f"held still for 2 s (halted {still['halted']}) and moved on with a new planner")
        session.close()
    assert still["halted"] and still["pose"] == held["pose"] and still["step"] == held["step"]


@pytest.mark.timeout(300)
def test_through_the_bridge_a_dead_planner_means_zero_velocity_and_a_new_one_drives_on(tmp_path):
    world, spec, _ = _episode()
    env = {**BRIDGE_ENV, "LFG_ROS2_ACTION_TIMEOUT_S": "3", "LFG_ROS2_ACTION_DEADLINE_S": str(ACTION_TIMEOUT_S)}
    with Stack.on_free_ports("safe-ros2", log_dir=tmp_path, env=env) as stack:
        stack.ensure(("perception", "mapping", "planner", "ros2"), timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        robot = CdrRobot(session, world, Pose2D(spec.start[0], spec.start[1], spec.heading_rad), seed=1).start()
        try:
            _wait_for_inputs(stack)
            start_episode(session, stack.robot_id, world="robot", seed=0, goal_category=spec.object_category,
                          max_steps=300)
            # killed mid-motion: the hard case, where the robot is driving when its planner goes
            _wait(lambda: (ep := state(stack, "ros2")["episode"]).get("step", 0) >= 6 and ep["moving"], 90,
                  "the robot did not move")
            killed = _kill(stack, "planner")
            time.sleep(3.0)  # the motion in flight ends within its timeout
            settled = robot.pose
            time.sleep(2.0)
            after = robot.commands.since(killed)
            moving = [t for t, linear, angular in after if linear or angular]
            stopped_s = (max(moving) if moving else killed) - killed
            zero_tail = [c for c in after if c[0] > killed + 3]
            pose_then = robot.pose
            halted = state(stack, "ros2")["episode"]
            steps_then = halted["step"]
            stack.start_service("planner")
            _wait(lambda: state(stack, "ros2")["episode"].get("step", 0) >= steps_then + 5, 90,
                  "the episode did not go on with a new planner")
        finally:
            robot.stop()
            session.close()
    print(f"\nbridge: planner killed at step {steps_then}; the last non-zero velocity came {stopped_s:.2f} s later; "
          f"{len(zero_tail)} zero commands in the 2 s after; halted {halted['halted']}; a new planner drove on")
    assert stopped_s <= 3.0
    assert len(zero_tail) >= 20 and all(linear == angular == 0.0 for _, linear, angular in zero_tail)
    assert halted["halted"] and pose_then.distance_to(settled) < 1e-6 and pose_then.yaw_rad == settled.yaw_rad
