"""A whole episode on a robot that is not the sim: the CDR test robot (lab/ros2_robot.py) publishes camera,
depth, CameraInfo, odometry and a segmentation node's output as ROS 2 CDR on zenoh-bridge-ros2dds keys, and
drives by the Twist it receives; services/ros2 turns them into frames and actions into velocity commands.
No ground truth crosses: the robot's world stays in the test, which judges success from the robot's pose."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from lab.episode_client import run_episode
from lab.ros2_robot import CdrRobot
from lab.stack import Stack
from services.sim.episodes import EpisodeTruth, generate_episode
from services.sim.service import episode_seed
from services.sim.worlds import load_world
from shared.bus import open_session
from shared.geometry import CameraModel, Pose2D

from .probes import metric, state

pytestmark = pytest.mark.integration

SEED = 3
BRIDGE_ENV = {"LFG_ROS2_SEGMENTATION_TOPIC": "/segmentation/instances",
              "LFG_ROS2_SEGMENTATION_LABELS_TOPIC": "/segmentation/labels",
              "LFG_ROS2_MAX_LINEAR_MPS": "0.5", "LFG_ROS2_MAX_ANGULAR_RPS": "1.5",
              "LFG_ROS2_MIN_DEPTH_M": "0.5"}  # the rendered camera's range, as the sim's


def _episode():
    camera = CameraModel()
    _, world, _ = load_world("procedural", None, SEED, Path("data"))
    spec = generate_episode(world, seed=episode_seed(SEED, 0), episode_id="cdr", camera=camera)
    return world, spec, EpisodeTruth.build(world, spec.object_category, camera=camera)


def _wait_for_inputs(stack: Stack, timeout_s: float = 30, inputs: int = 6) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if len(state(stack, "ros2")["inputs_age_s"]) >= inputs:
            return
        time.sleep(0.2)
    raise AssertionError(f"the bridge did not hear the robot: {state(stack, 'ros2')}")


@pytest.mark.timeout(400)
def test_a_realtime_episode_through_the_ros2_bridge_reaches_the_goal(tmp_path):
    world, spec, truth = _episode()
    with Stack.on_free_ports("ros2", log_dir=tmp_path, env=BRIDGE_ENV) as stack:
        stack.ensure(("perception", "mapping", "planner", "ros2"), timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        robot = CdrRobot(session, world, Pose2D(spec.start[0], spec.start[1], spec.heading_rad), seed=SEED).start()
        try:
            _wait_for_inputs(stack)
            wall = time.monotonic()
            started, result, status = run_episode(session, stack.robot_id, timeout_s=330, world="robot", seed=0,
                                                  goal_category=spec.object_category, max_steps=300)
            wall_s = time.monotonic() - wall
            metrics = httpx.get(f"http://127.0.0.1:{stack.http_ports['ros2']}/metrics", timeout=5).text
        finally:
            robot.stop()
            session.close()
    final = robot.pose
    print(f"\nCDR robot, goal {spec.object_category}: {result.end_reason} after {result.steps} steps, "
          f"{result.path_length_m:.2f} m in {wall_s:.0f} s; distance to the goal "
          f"{truth.euclidean_to_goal(final):.2f} m, {robot.collisions} wall contacts")
    assert started.geodesic_start_m is None and result.success is None  # the bridge cannot know them
    assert result.end_reason == "stop"
    assert truth.is_success(final), f"stopped {truth.euclidean_to_goal(final):.2f} m from the goal"
    assert 'lfg_ros2_frames_total' in metrics


@pytest.mark.timeout(300)
def test_the_real_detector_runs_in_the_loop_on_the_robots_camera(tmp_path):
    """Rendered frames are not photographs: here the ssd detector must run on every frame and publish, not
    find the goal (tests/unit/test_detectors_ssd.py checks what it finds in photographs)."""
    world, spec, _ = _episode()
    env = {k: v for k, v in BRIDGE_ENV.items() if "SEGMENTATION" not in k} | {"LFG_PERCEPTION_DETECTOR": "ssd"}
    with Stack.on_free_ports("ros2-ssd", log_dir=tmp_path, env=env) as stack:
        stack.ensure(("perception", "mapping", "planner", "ros2"), timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        robot = CdrRobot(session, world, Pose2D(spec.start[0], spec.start[1], spec.heading_rad), seed=SEED,
                         segmentation=False).start()
        try:
            _wait_for_inputs(stack, inputs=4)
            _, result, _ = run_episode(session, stack.robot_id, timeout_s=200, world="robot", seed=0,
                                       goal_category=spec.object_category, max_steps=12)
            perception = state(stack, "perception")
            unanswered = metric(stack, "mapping", "lfg_mapping_frames_without_detections_total")
        finally:
            robot.stop()
            session.close()
    print(f"\nssd in the loop: {result.steps} steps ({result.end_reason}), {perception['frames']} frames detected, "
          f"{perception['detect_ms_mean']} ms a frame, labels of the last: {perception['last']['labels']}")
    assert perception["detector"] == "ssd" and perception["frames"] >= result.steps >= 1
    assert unanswered == 0  # every frame's detections reached mapping in time
