"""The ROS 2 side of the bridge: CDR bytes as ROS 2 lays them out, keys as the bridges name them, and the
converters between ROS messages and our frames. Bytes are checked three ways: against the CDR layout built
by hand with struct (Twist, Image), against golden files of rosbags' own serialisation (every type the bridge
reads or writes; LFG_UPDATE_GOLDEN=1 writes them again), and by fuzzing the decoder with any bytes."""

from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.ros2.codec import (
    CAMERA_INFO,
    IMAGE,
    MARKER_ARRAY,
    MESSAGE_TYPES,
    OCCUPANCY_GRID,
    ODOMETRY,
    POSE_STAMPED,
    STRING,
    TWIST,
    RosCodec,
    RosDecodeError,
)
from services.ros2.convert import (
    RosConversionError,
    camera_of,
    depth_of,
    header,
    instance_ids_of,
    labels_of,
    marker,
    marker_array,
    occupancy_grid,
    point,
    pose_of,
    pose_stamped,
    quaternion,
    rgb_of,
    twist,
)
from shared.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec
from shared.keys import KeyExprError

GOLDEN = Path(__file__).with_name("golden") / "ros2"
CODEC = RosCodec("jazzy")


def _cdr_string(text: str) -> bytes:
    raw = text.encode() + b"\x00"
    return struct.pack("<I", len(raw)) + raw


def _pad(buffer: bytes, alignment: int) -> bytes:
    """CDR aligns each primitive to its size, counted from the end of the 4-byte encapsulation header."""
    return buffer + b"\x00" * (-(len(buffer) - 4) % alignment)


def _image_cdr(sec: int, nanosec: int, frame_id: str, height: int, width: int, encoding: str, big_endian: int,
               step: int, data: bytes) -> bytes:
    """sensor_msgs/Image as plain little-endian CDR, built from the IDL by hand."""
    out = b"\x00\x01\x00\x00" + struct.pack("<iI", sec, nanosec) + _cdr_string(frame_id)
    out = _pad(out, 4) + struct.pack("<II", height, width) + _cdr_string(encoding)
    out += struct.pack("<B", big_endian)
    out = _pad(out, 4) + struct.pack("<I", step)
    return out + struct.pack("<I", len(data)) + data


def test_a_twist_is_six_little_endian_doubles_after_the_encapsulation_header():
    assert CODEC.encode(twist(CODEC, 0.25, -0.5)) == b"\x00\x01\x00\x00" + struct.pack("<6d", 0.25, 0, 0, 0, 0, -0.5)


def test_colour_images_built_by_hand_decode_to_rgb_with_their_row_padding_dropped():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = b"".join(row.tobytes() + b"\xee\xee\xee" for row in rgb)  # step 12 for 9 bytes of pixels
    message = CODEC.decode(_image_cdr(5, 7, "camera", 2, 3, "rgb8", 0, 12, padded), IMAGE)
    assert message.header.frame_id == "camera" and message.header.stamp.nanosec == 7
    np.testing.assert_array_equal(rgb_of(message), rgb)
    bgr = rgb[:, :, ::-1].copy()
    np.testing.assert_array_equal(rgb_of(CODEC.decode(_image_cdr(0, 0, "c", 2, 3, "bgr8", 0, 9, bgr.tobytes()),
                                                      IMAGE)), rgb)


def test_depth_in_millimetres_or_metres_becomes_metres_with_zero_for_no_return():
    millimetres = np.array([[0, 1500], [65535, 250]], dtype=np.uint16)
    little = CODEC.decode(_image_cdr(0, 0, "d", 2, 2, "16UC1", 0, 4, millimetres.tobytes()), IMAGE)
    big = CODEC.decode(_image_cdr(0, 0, "d", 2, 2, "16UC1", 1, 4, millimetres.astype(">u2").tobytes()), IMAGE)
    expected = np.array([[0.0, 1.5], [65.535, 0.25]], dtype=np.float32)
    np.testing.assert_allclose(depth_of(little), expected)
    np.testing.assert_allclose(depth_of(big), expected)
    metres = np.array([[np.nan, 2.0], [np.inf, -1.0]], dtype=np.float32)
    converted = depth_of(CODEC.decode(_image_cdr(0, 0, "d", 2, 2, "32FC1", 0, 8, metres.tobytes()), IMAGE))
    np.testing.assert_array_equal(converted, np.array([[0.0, 2.0], [0.0, 0.0]], dtype=np.float32))


def test_images_that_do_not_add_up_are_refused_with_the_reason():
    with pytest.raises(RosConversionError, match="does not fit"):
        rgb_of(CODEC.decode(_image_cdr(0, 0, "c", 2, 3, "rgb8", 0, 9, bytes(10)), IMAGE))
    with pytest.raises(RosConversionError, match="yuv422"):
        rgb_of(CODEC.decode(_image_cdr(0, 0, "c", 1, 1, "yuv422", 0, 2, bytes(2)), IMAGE))
    with pytest.raises(RosConversionError, match="negative"):
        instance_ids_of(CODEC.decode(_image_cdr(0, 0, "s", 1, 1, "32SC1", 0, 4, struct.pack("<i", -3)), IMAGE))
    with pytest.raises(RosConversionError, match="JSON"):
        labels_of(CODEC.types[STRING](data="[1, 2]"))


def test_intrinsics_and_heading_come_from_camera_info_and_odometry():
    message = CODEC.decode(_golden_messages()[CAMERA_INFO], CAMERA_INFO)
    camera = camera_of(message, height_m=0.5, min_depth_m=0.3, max_depth_m=4.0)
    assert (camera.focal_px, camera.focal_y_px, camera.cx, camera.cy) == (525.0, 520.0, 319.5, 239.5)
    pose = pose_of(CODEC.decode(_golden_messages()[ODOMETRY], ODOMETRY))
    assert (pose.x_m, pose.y_m) == (1.5, -2.0) and pose.yaw_rad == pytest.approx(math.radians(120))
    message.k = np.zeros(9)
    with pytest.raises(RosConversionError, match="focal"):
        camera_of(message, height_m=0.5, min_depth_m=0.3, max_depth_m=4.0)


def test_occupancy_cells_map_to_ros_values_row_by_row():
    cells = np.array([[UNKNOWN, FREE], [OCCUPIED, FREE]], dtype=np.uint8)
    grid = CODEC.decode(CODEC.encode(occupancy_grid(CODEC, cells, GridSpec(1.0, 2.0, 0.05, 2, 2), 3.5, "odom")),
                        OCCUPANCY_GRID)
    assert grid.data.tolist() == [-1, 0, 100, 0]
    assert (grid.info.width, grid.info.height, grid.info.origin.position.x) == (2, 2, 1.0)


# ---------------------------------------------------------------------------------------------- golden bytes

def _golden_messages() -> dict[str, bytes]:
    t, c = CODEC.types, CODEC
    rgb = np.arange(2 * 2 * 3, dtype=np.uint8)
    odometry = t[ODOMETRY](
        header=header(c, 10.25, "odom"), child_frame_id="base_link",
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](position=point(c, 1.5, -2.0),
                                             orientation=quaternion(c, math.radians(120))),
            covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist(c, 0.1, 0.2), covariance=np.zeros(36)))
    info = t[CAMERA_INFO](header=header(c, 10.0, "camera"), height=480, width=640, distortion_model="plumb_bob",
                          d=np.zeros(5), k=np.array([525.0, 0, 319.5, 0, 520.0, 239.5, 0, 0, 1]),
                          r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0, binning_y=0,
                          roi=t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                    do_rectify=False))
    image = t[IMAGE](header=header(c, 10.0, "camera"), height=2, width=2, encoding="rgb8", is_bigendian=0, step=6,
                     data=rgb)
    cells = np.array([[UNKNOWN, FREE, OCCUPIED]], dtype=np.uint8)
    markers = marker_array(c, [marker(c, ns="frontiers", marker_id=1, kind=8, stamp=10.0, frame_id="odom",
                                      points=[(1.0, 2.0)], text="chair pos 0.80 neg 0.10")])
    messages = {IMAGE: image, CAMERA_INFO: info, ODOMETRY: odometry, TWIST: twist(c, 0.25, -0.3),
                POSE_STAMPED: pose_stamped(c, 3.0, 4.0, 0.5, 10.0, "odom"),
                OCCUPANCY_GRID: occupancy_grid(c, cells, GridSpec(0.0, 0.0, 0.05, 1, 3), 10.0, "odom"),
                MARKER_ARRAY: markers, STRING: t[STRING](data=json.dumps({"3": "chair"}))}
    assert set(messages) == set(MESSAGE_TYPES)
    return {msgtype: CODEC.encode(message) for msgtype, message in messages.items()}


@pytest.mark.parametrize("msgtype", MESSAGE_TYPES)
def test_every_message_type_keeps_the_bytes_of_rosbags_serialisation(msgtype):
    path = GOLDEN / f"{msgtype.replace('/', '.')}.cdr.hex"
    produced = _golden_messages()[msgtype]
    if os.environ.get("LFG_UPDATE_GOLDEN"):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(produced.hex() + "\n")
    assert produced == bytes.fromhex(path.read_text().strip())
    assert CODEC.encode(CODEC.decode(produced, msgtype)) == produced


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(MESSAGE_TYPES), st.data())
def test_any_bytes_decode_or_raise_ros_decode_error(msgtype, data):
    golden = _golden_messages()[msgtype]
    payload = data.draw(st.one_of(st.binary(max_size=300),
                                  st.builds(lambda cut, junk: golden[:cut] + junk,
                                            st.integers(0, len(golden)), st.binary(max_size=16))))
    try:
        CODEC.decode(payload, msgtype)
    except RosDecodeError:
        pass


# ---------------------------------------------------------------------------------------------- keys

def test_keys_follow_the_ros2dds_bridge_and_rmw_zenoh():
    assert RosCodec().key("/camera/color/image_raw", IMAGE) == "camera/color/image_raw"
    assert RosCodec(namespace="/bot1").key("odom", ODOMETRY) == "bot1/odom"
    assert RosCodec(namespace="/bot1").key("/odom", ODOMETRY) == "odom"  # absolute names take no namespace
    key = RosCodec("jazzy", "rmw_zenoh", domain_id=7).key("/cmd_vel", TWIST)
    assert key == f"7/cmd_vel/geometry_msgs::msg::dds_::Twist_/{CODEC.store.hash_rihs01(TWIST)}"
    assert key.rsplit("/", 1)[1].startswith("RIHS01_")
    with pytest.raises(KeyExprError):
        RosCodec().key("/camera//image", IMAGE)
