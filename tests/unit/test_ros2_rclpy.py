"""Interoperability with ROS 2 itself: rclpy (ROS 2 Kilted's wheels, FastCDR) reads every message the bridge
writes and writes every message the bridge reads. CDR leaves alignment padding undefined (FastCDR leaves
what was in memory), so messages are compared, not padding bytes."""

from __future__ import annotations

import importlib
import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from services.ros2.codec import CAMERA_INFO, IMAGE, MESSAGE_TYPES, ODOMETRY, RosCodec
from services.ros2.convert import camera_of, depth_of, occupancy_grid, pose_of, rgb_of, twist
from shared.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec

GOLDEN = Path(__file__).with_name("golden") / "ros2"
KILTED = RosCodec("kilted")


def _ros_class(msgtype: str):
    package, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


@pytest.mark.parametrize("msgtype", MESSAGE_TYPES)
def test_ros2_reads_and_writes_back_the_same_message_for_every_golden_file(msgtype):
    ours = bytes.fromhex((GOLDEN / f"{msgtype.replace('/', '.')}.cdr.hex").read_text().strip())
    theirs = serialize_message(deserialize_message(ours, _ros_class(msgtype)))
    assert len(theirs) == len(ours)
    assert KILTED.encode(KILTED.decode(theirs, msgtype)) == ours


def test_images_camera_info_and_odometry_written_by_ros2_convert_as_the_bridge_expects():
    from geometry_msgs.msg import Quaternion
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image

    rgb = np.arange(3 * 4 * 3, dtype=np.uint8).reshape(3, 4, 3)
    colour = Image(height=3, width=4, encoding="bgr8", step=16)  # 4 bytes of padding per row
    colour.data = b"".join(row[:, ::-1].tobytes() + bytes(4) for row in rgb)
    np.testing.assert_array_equal(rgb_of(KILTED.decode(serialize_message(colour), IMAGE)), rgb)

    depth = Image(height=1, width=3, encoding="16UC1", step=6, data=np.array([0, 1250, 4000], "<u2").tobytes())
    np.testing.assert_allclose(depth_of(KILTED.decode(serialize_message(depth), IMAGE)), [[0.0, 1.25, 4.0]])

    info = CameraInfo(width=640, height=480, k=[600.0, 0.0, 320.5, 0.0, 601.0, 240.5, 0.0, 0.0, 1.0])
    camera = camera_of(KILTED.decode(serialize_message(info), CAMERA_INFO), height_m=0.6, min_depth_m=0.2,
                       max_depth_m=5.0)
    assert (camera.focal_px, camera.focal_y_px, camera.cx, camera.cy) == (600.0, 601.0, 320.5, 240.5)

    odometry = Odometry()
    odometry.pose.pose.position.x, odometry.pose.pose.position.y = 2.0, -1.0
    odometry.pose.pose.orientation = Quaternion(z=math.sin(-0.4), w=math.cos(-0.4))
    pose = pose_of(KILTED.decode(serialize_message(odometry), ODOMETRY))
    assert (pose.x_m, pose.y_m) == (2.0, -1.0) and pose.yaw_rad == pytest.approx(-0.8)


def test_commands_and_maps_written_by_the_bridge_read_in_ros2_as_meant():
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import OccupancyGrid

    command = deserialize_message(KILTED.encode(twist(KILTED, 0.2, -0.5)), Twist)
    assert (command.linear.x, command.angular.z) == (0.2, -0.5)
    cells = np.array([[UNKNOWN, FREE], [OCCUPIED, FREE]], dtype=np.uint8)
    grid = deserialize_message(KILTED.encode(occupancy_grid(KILTED, cells, GridSpec(1.0, 2.0, 0.05, 2, 2), 7.5,
                                                             "odom")), OccupancyGrid)
    assert list(grid.data) == [-1, 0, 100, 0] and grid.header.frame_id == "odom"
    assert grid.info.resolution == pytest.approx(0.05) and grid.info.origin.position.x == 1.0  # float32 resolution
    assert (grid.header.stamp.sec, grid.header.stamp.nanosec) == (7, 500_000_000)
