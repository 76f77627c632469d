"""A whole episode on a robot that is not the sim: the CDR test robot (lab/ros2_robot.py) publishes camera,
depth, CameraInfo, odometry and a segmentation node's output as ROS 2 CDR on zenoh-bridge-ros2dds keys, and
drives by the Twist it receives; services/ros2 turns them into frames and actions into velocity commands.
No ground truth crosses: the robot's world stays in the test, which judges success from the robot's pose."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

from lab.episode_client import run_episode, start_episode
from lab.ros2_robot import CdrRobot
from lab.stack import Stack
from services.ros2.codec import MARKER_ARRAY, OCCUPANCY_GRID, POSE_STAMPED
from services.sim.episodes import EpisodeTruth, generate_episode
from services.sim.service import episode_seed
from services.sim.worlds import load_world
from shared.bus import open_session
from shared.geometry import CameraModel, Pose2D
from shared.keys import Stream, key_expr
from shared.messages import Subgoal, decode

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
        shown: dict[str, list[bytes]] = {"lfg_nav/map": [], "lfg_nav/markers": []}  # what RViz would draw
        viewers = [session.declare_subscriber(key, lambda sample, key=key: shown[key].append(sample.payload.to_bytes()))
                   for key in shown]
        try:
            _wait_for_inputs(stack)
            wall = time.monotonic()
            started, result, status = run_episode(session, stack.robot_id, timeout_s=330, world="robot", seed=0,
                                                  goal_category=spec.object_category, max_steps=300)
            wall_s = time.monotonic() - wall
            ended = time.monotonic()
            time.sleep(2.0)
            after_end = robot.commands.since(ended)  # zero for a moment, then silence (no fight with a joystick)
            metrics = httpx.get(f"http://127.0.0.1:{stack.http_ports['ros2']}/metrics", timeout=5).text
        finally:
            for viewer in viewers:
                viewer.undeclare()
            robot.stop()
            session.close()
    final = robot.pose
    grid = robot.codec.decode(shown["lfg_nav/map"][-1], OCCUPANCY_GRID)
    markers = robot.codec.decode(shown["lfg_nav/markers"][-1], MARKER_ARRAY).markers
    print(f"RViz: {len(shown['lfg_nav/map'])} maps (last {grid.info.width}x{grid.info.height} cells, "
          f"{int((grid.data == 0).sum())} free), {len(shown['lfg_nav/markers'])} marker arrays (last: "
          f"{sorted({m.ns for m in markers})})")
    print(f"\nCDR robot, goal {spec.object_category}: {result.end_reason} after {result.steps} steps, "
          f"{result.path_length_m:.2f} m in {wall_s:.0f} s; distance to the goal "
          f"{truth.euclidean_to_goal(final):.2f} m, {robot.collisions} wall contacts")
    assert started.geodesic_start_m is None and result.success is None  # the bridge cannot know them
    assert result.end_reason == "stop"
    assert truth.is_success(final), f"stopped {truth.euclidean_to_goal(final):.2f} m from the goal"
    assert 'lfg_ros2_frames_total' in metrics
    assert after_end and all(c[1] == c[2] == 0.0 for c in after_end) and max(c[0] for c in after_end) < ended + 1.5
    assert len(shown["lfg_nav/map"]) >= result.steps // 2 and (grid.data == 0).sum() > 100
    assert {"frontiers", "clusters"} & {m.ns for m in markers} and len(shown["lfg_nav/markers"]) >= result.steps // 2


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


@pytest.mark.timeout(200)
def test_with_nav2_output_the_subgoal_goes_out_as_goal_pose_and_the_bridge_does_not_drive(tmp_path):
    world, spec, _ = _episode()
    env = BRIDGE_ENV | {"LFG_ROS2_OUTPUT": "goal_pose"}
    with Stack.on_free_ports("ros2-nav2", log_dir=tmp_path, env=env) as stack:
        stack.ensure(("perception", "mapping", "planner", "ros2"), timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        robot = CdrRobot(session, world, Pose2D(spec.start[0], spec.start[1], spec.heading_rad), seed=SEED).start()
        goals: list[bytes] = []
        subgoals: list[bytes] = []
        viewers = [session.declare_subscriber("goal_pose", lambda s: goals.append(s.payload.to_bytes())),
                   session.declare_subscriber(key_expr(stack.robot_id, Stream.SUBGOAL),
                                              lambda s: subgoals.append(s.payload.to_bytes()))]
        try:
            _wait_for_inputs(stack)
            start_episode(session, stack.robot_id, world="robot", seed=0, goal_category=spec.object_category,
                          max_steps=100)
            deadline = time.monotonic() + 60
            while not goals and time.monotonic() < deadline:
                time.sleep(0.2)
            time.sleep(1.0)
            commands = robot.commands.since(0.0)
        finally:
            for viewer in viewers:
                viewer.undeclare()
            robot.stop()
            session.close()
    goal = robot.codec.decode(goals[-1], POSE_STAMPED)
    targets = {(s.target_x_m, s.target_y_m) for s in (decode(p, Subgoal) for p in subgoals)}
    print(f"\nNav2 output: {len(goals)} goal poses from {len(subgoals)} subgoals; last at "
          f"({goal.pose.position.x:.2f}, {goal.pose.position.y:.2f}) in {goal.header.frame_id}")
    assert goal.header.frame_id == "odom" and (goal.pose.position.x, goal.pose.position.y) in targets
    assert commands and all(linear == angular == 0.0 for _, linear, angular in commands)
