"""Pure converters between ROS 2 messages (rosbags' message objects) and the arrays and values of our
contracts. No bus, no clock: every function takes what it needs.

Conventions (REP 103, REP 117, sensor_msgs/image_encodings):
- depth ``16UC1`` is millimetres, ``32FC1`` metres; 0, NaN and +-inf are "no return", which our
  frames carry as 0;
- colour ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` and ``mono8`` become RGB uint8;
- the odometry frame is our world frame: x, y in metres and the yaw of the base's quaternion;
- occupancy grids use -1 unknown, 0 free, 100 occupied.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from shared.geometry import FREE, OCCUPIED, UNKNOWN, CameraModel, GridSpec, Pose2D

from .codec import RosCodec


class RosConversionError(ValueError):
    """A well-formed ROS message whose content the bridge cannot use (an encoding it does not know, a
    size that does not add up)."""


_COLOUR_CHANNELS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)),
                    "bgra8": (4, (2, 1, 0)), "mono8": (1, (0, 0, 0))}
_DEPTH_ENCODINGS = {"16UC1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001), "32FC1": (np.float32, 1.0)}
_ID_ENCODINGS = {"32SC1": np.int32, "16UC1": np.uint16, "mono16": np.uint16, "8UC1": np.uint8, "mono8": np.uint8}


def stamp_s(ros_header: Any) -> float:
    return ros_header.stamp.sec + ros_header.stamp.nanosec * 1e-9


def _pixels(image: Any, dtype: Any, channels: int) -> np.ndarray:
    """The image's data as [height, width, channels] of dtype, honouring its step (row padding) and
    byte order."""
    itemsize = np.dtype(dtype).itemsize
    row_bytes = image.width * channels * itemsize
    if image.height < 1 or image.width < 1 or image.step < row_bytes or len(image.data) < image.step * image.height:
        raise RosConversionError(f"{image.encoding} image {image.width}x{image.height} with step {image.step} "
                                 f"does not fit its {len(image.data)} bytes")
    rows = np.asarray(image.data, dtype=np.uint8)[: image.step * image.height].reshape(image.height, image.step)
    order = ">" if image.is_bigendian else "<"
    typed = np.ascontiguousarray(rows[:, :row_bytes]).view(np.dtype(dtype).newbyteorder(order))
    return typed.reshape(image.height, image.width, channels).astype(dtype, copy=False)


def rgb_of(image: Any) -> np.ndarray:
    """uint8 [H, W, 3] RGB of a colour or mono image."""
    if image.encoding not in _COLOUR_CHANNELS:
        raise RosConversionError(f"colour image encoding {image.encoding!r} is not one of {sorted(_COLOUR_CHANNELS)}")
    channels, order = _COLOUR_CHANNELS[image.encoding]
    pixels = _pixels(image, np.uint8, channels)
    return np.ascontiguousarray(pixels[:, :, list(order)])


def depth_of(image: Any) -> np.ndarray:
    """float32 [H, W] metres along the optical axis; 0 where the camera had no return."""
    if image.encoding not in _DEPTH_ENCODINGS:
        raise RosConversionError(f"depth image encoding {image.encoding!r} is not one of {sorted(_DEPTH_ENCODINGS)}")
    dtype, to_metres = _DEPTH_ENCODINGS[image.encoding]
    metres = _pixels(image, dtype, 1)[:, :, 0].astype(np.float32) * np.float32(to_metres)
    return np.where(np.isfinite(metres) & (metres > 0), metres, np.float32(0.0)).astype(np.float32)


def instance_ids_of(image: Any) -> np.ndarray:
    """int32 [H, W] instance ids of a segmentation image (0: nothing)."""
    if image.encoding not in _ID_ENCODINGS:
        raise RosConversionError(f"segmentation encoding {image.encoding!r} is not one of {sorted(_ID_ENCODINGS)}")
    ids = _pixels(image, _ID_ENCODINGS[image.encoding], 1)[:, :, 0].astype(np.int32)
    if (ids < 0).any():
        raise RosConversionError("segmentation holds negative instance ids")
    return ids


def labels_of(message: Any) -> dict[int, str]:
    """The labels of a segmentation's instance ids, from a std_msgs/String holding a JSON object
    ``{"<id>": "<label>"}``."""
    try:
        table = json.loads(message.data)
        labels = {int(k): str(v) for k, v in table.items()}
    except (ValueError, TypeError, AttributeError) as exc:
        raise RosConversionError(f"segmentation labels are not a JSON object of id: label ({exc})") from None
    return labels


def camera_of(info: Any, *, height_m: float, min_depth_m: float, max_depth_m: float) -> CameraModel:
    """The pinhole camera of a CameraInfo (its k matrix: fx, fy, cx, cy)."""
    k = np.asarray(info.k, dtype=np.float64)
    if k.shape != (9,) or not np.isfinite(k).all() or k[0] <= 0 or k[4] <= 0:
        raise RosConversionError(f"CameraInfo k {k.tolist()} has no positive focal lengths")
    if info.width < 1 or info.height < 1:
        raise RosConversionError(f"CameraInfo size {info.width}x{info.height}")
    return CameraModel.from_intrinsics(int(info.width), int(info.height), fx_px=float(k[0]), fy_px=float(k[4]),
                                       cx_px=float(k[2]), cy_px=float(k[5]), height_m=height_m,
                                       min_depth_m=min_depth_m, max_depth_m=max_depth_m)


def yaw_of(q: Any) -> float:
    """Rotation about z of a quaternion (the base's heading; roll and pitch are ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def pose_of(odometry: Any) -> Pose2D:
    p = odometry.pose.pose
    values = (p.position.x, p.position.y, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
    if not all(math.isfinite(v) for v in values):
        raise RosConversionError("odometry pose is not finite")
    return Pose2D(float(p.position.x), float(p.position.y), yaw_of(p.orientation))


# ---------------------------------------------------------------------------------------------- outputs

def header(codec: RosCodec, stamp: float, frame_id: str) -> Any:
    t = codec.types
    sec = int(math.floor(stamp))
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=int((stamp - sec) * 1e9)),
                                    frame_id=frame_id)


def quaternion(codec: RosCodec, yaw_rad: float) -> Any:
    return codec.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def point(codec: RosCodec, x: float, y: float, z: float = 0.0) -> Any:
    return codec.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))


def image(codec: RosCodec, array: np.ndarray, encoding: str, stamp: float, frame_id: str) -> Any:
    """A sensor_msgs/Image of an [H, W] or [H, W, C] array in its machine's byte order (little-endian)."""
    height = array.shape[0]
    data = np.ascontiguousarray(array).view(np.uint8).reshape(-1)
    return codec.types["sensor_msgs/msg/Image"](header=header(codec, stamp, frame_id), height=height,
                                                width=array.shape[1], encoding=encoding, is_bigendian=0,
                                                step=data.size // height, data=data)


def twist(codec: RosCodec, linear_mps: float, angular_rps: float) -> Any:
    vector = codec.types["geometry_msgs/msg/Vector3"]
    return codec.types["geometry_msgs/msg/Twist"](linear=vector(x=float(linear_mps), y=0.0, z=0.0),
                                                  angular=vector(x=0.0, y=0.0, z=float(angular_rps)))


def pose_stamped(codec: RosCodec, x_m: float, y_m: float, yaw_rad: float, stamp: float, frame_id: str) -> Any:
    t = codec.types
    pose = t["geometry_msgs/msg/Pose"](position=point(codec, x_m, y_m), orientation=quaternion(codec, yaw_rad))
    return t["geometry_msgs/msg/PoseStamped"](header=header(codec, stamp, frame_id), pose=pose)


_GRID_VALUES = np.full(256, -1, dtype=np.int8)
_GRID_VALUES[[UNKNOWN, FREE, OCCUPIED]] = [-1, 0, 100]


def occupancy_grid(codec: RosCodec, cells: np.ndarray, spec: GridSpec, stamp: float, frame_id: str) -> Any:
    """A nav_msgs/OccupancyGrid of our cells (row = y, col = x, as REP 103's grid has them)."""
    t = codec.types
    rows, cols = cells.shape
    origin = t["geometry_msgs/msg/Pose"](position=point(codec, spec.origin_x_m, spec.origin_y_m),
                                         orientation=quaternion(codec, 0.0))
    info = t["nav_msgs/msg/MapMetaData"](map_load_time=header(codec, stamp, "").stamp, resolution=float(spec.cell_m),
                                         width=int(cols), height=int(rows), origin=origin)
    data = _GRID_VALUES[np.asarray(cells, dtype=np.uint8)].reshape(-1)
    return t["nav_msgs/msg/OccupancyGrid"](header=header(codec, stamp, frame_id), info=info, data=data)


def _colour(codec: RosCodec, r: float, g: float, b: float, a: float = 1.0) -> Any:
    return codec.types["std_msgs/msg/ColorRGBA"](r=float(r), g=float(g), b=float(b), a=float(a))


def marker(codec: RosCodec, *, ns: str, marker_id: int, kind: int, stamp: float, frame_id: str,
           points: list[tuple[float, float]] = (), colours: list[tuple[float, float, float]] = (),
           position: tuple[float, float] = (0.0, 0.0), scale_m: float = 0.1, text: str = "",
           colour: tuple[float, float, float] = (1.0, 1.0, 1.0), action: int = 0) -> Any:
    """One visualization_msgs/Marker with the fields every distribution has; the rest at their defaults."""
    t = codec.types
    fields = _marker_defaults(codec)
    fields.update(
        header=header(codec, stamp, frame_id), ns=ns, id=int(marker_id), type=int(kind), action=int(action),
        pose=t["geometry_msgs/msg/Pose"](position=point(codec, *position, 0.1), orientation=quaternion(codec, 0.0)),
        scale=t["geometry_msgs/msg/Vector3"](x=scale_m, y=scale_m, z=scale_m), color=_colour(codec, *colour),
        points=[point(codec, x, y) for x, y in points], colors=[_colour(codec, *c) for c in colours], text=text)
    return t["visualization_msgs/msg/Marker"](**fields)


def _marker_defaults(codec: RosCodec) -> dict[str, Any]:
    """Empty values of the Marker fields that only newer distributions have (texture, mesh file)."""
    t = codec.types
    defaults: dict[str, Any] = {"lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                                "frame_locked": False, "mesh_resource": "", "mesh_use_embedded_materials": False}
    fields = t["visualization_msgs/msg/Marker"].__dataclass_fields__
    if "texture" in fields:
        defaults.update(texture_resource="", uv_coordinates=[],
                        texture=t["sensor_msgs/msg/CompressedImage"](header=header(codec, 0.0, ""), format="",
                                                                     data=np.zeros(0, np.uint8)),
                        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)))
    return defaults


def marker_array(codec: RosCodec, markers: list[Any]) -> Any:
    return codec.types["visualization_msgs/msg/MarkerArray"](markers=markers)
