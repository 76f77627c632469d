"""ROS 2 messages as CDR bytes, and the Zenoh keys a ROS 2 topic appears on.

The CDR codec is rosbags' (pure Python, its type store for the configured ROS distribution: message
layouts differ between distributions, e.g. visualization_msgs/Marker gained fields after Humble).
Two key conventions, one row each in KEY_STYLES:

- ``ros2dds``: zenoh-bridge-ros2dds / zenoh-plugin-ros2dds, a ROS topic ``/ns/x`` is the key ``ns/x``
  and the payload is the CDR message with its 4-byte encapsulation header;
- ``rmw_zenoh``: ROS 2's own Zenoh middleware, ``<domain>/<topic>/<dds type>/<type hash>``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from rosbags.typesys import Stores, get_typestore

from shared.keys import ros_topic

Distro = Literal["humble", "jazzy", "kilted"]
KeyStyle = Literal["ros2dds", "rmw_zenoh"]
MAX_MESSAGE_BYTES = 32 * 1024 * 1024  # a 1920x1080 rgb8 image is 6 MB

_STORES = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}

# the message types the bridge reads or writes
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
MESSAGE_TYPES = (IMAGE, CAMERA_INFO, ODOMETRY, TWIST, POSE_STAMPED, OCCUPANCY_GRID, MARKER_ARRAY, STRING)


class RosDecodeError(ValueError):
    """Bytes that are not a CDR message of the expected type."""


class RosCodec:
    """CDR (de)serialisation and key naming for one ROS 2 distribution."""

    def __init__(self, distro: Distro = "jazzy", key_style: KeyStyle = "ros2dds", namespace: str = "",
                 domain_id: int = 0) -> None:
        self.store = get_typestore(_STORES[distro])
        self.types = self.store.types
        self.key_style = key_style
        self.namespace = ros_topic(namespace).strip("/") if namespace else ""
        self.domain_id = domain_id
        self._keys: dict[tuple[str, str], str] = {}  # the bridge puts on the same few keys at 20 Hz

    def encode(self, message: Any) -> bytes:
        return bytes(self.store.serialize_cdr(message, message.__msgtype__))

    def decode(self, payload: bytes, msgtype: str) -> Any:
        if len(payload) > MAX_MESSAGE_BYTES:
            raise RosDecodeError(f"{len(payload)} bytes is more than a {msgtype} may be here ({MAX_MESSAGE_BYTES})")
        try:
            return self.store.deserialize_cdr(payload, msgtype)
        except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ... on bad bytes
            raise RosDecodeError(f"not a CDR {msgtype}: {type(exc).__name__}: {str(exc)[:200]}") from None

    def key(self, topic: str, msgtype: str) -> str:
        """The Zenoh key the topic's messages travel on (the namespace, if any, goes in front)."""
        if (topic, msgtype) not in self._keys:
            name = ros_topic(topic).strip("/")
            if self.namespace and not topic.startswith("/"):  # ROS puts the namespace before relative names only
                name = f"{self.namespace}/{name}"
            self._keys[(topic, msgtype)] = KEY_STYLES[self.key_style].key(self, name, msgtype)
        return self._keys[(topic, msgtype)]

    def dds_type_name(self, msgtype: str) -> str:
        package, kind, name = msgtype.split("/")
        return f"{package}::{kind}::dds_::{name}_"


@dataclass(frozen=True)
class _KeyStyleRow:
    key: Callable[[RosCodec, str, str], str]


KEY_STYLES: dict[str, _KeyStyleRow] = {
    "ros2dds": _KeyStyleRow(lambda codec, name, msgtype: name),
    "rmw_zenoh": _KeyStyleRow(lambda codec, name, msgtype: f"{codec.domain_id}/{name}/"
                              f"{codec.dds_type_name(msgtype)}/{codec.store.hash_rihs01(msgtype)}"),
}
