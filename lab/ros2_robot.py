"""A test robot that is not the sim: it speaks only ROS 2 CDR on bridge keys, as a robot behind
zenoh-bridge-ros2dds does.

It renders the sim's worlds from its pose and publishes what a robot's drivers would: colour
(``rgb8``), depth (``16UC1`` millimetres, 0 for no return), CameraInfo, odometry and, like a
segmentation node, an instance-id image (``32SC1``) with its labels (``std_msgs/String``, JSON).
It integrates the ``geometry_msgs/Twist`` it receives at ``rate_hz`` with multiplicative noise,
stops at walls, and, like a base controller, holds still when no command came for
``cmd_timeout_s``. Everything it knows of the world stays in this process: only CDR leaves it.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from services.ros2.codec import CAMERA_INFO, IMAGE, ODOMETRY, STRING, TWIST, RosCodec, RosDecodeError
from services.ros2.convert import header, image, point, quaternion
from services.sim.render import Renderer
from services.sim.world import World
from shared.geometry import CameraModel, Pose2D, wrap_angle

MOTION_SUBSTEP_M = 0.025


@dataclass
class CommandLog:
    """Every velocity command the robot received: (its clock, linear m/s, angular rad/s)."""

    entries: list[tuple[float, float, float]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, linear: float, angular: float) -> None:
        with self.lock:
            self.entries.append((time.monotonic(), linear, angular))

    def since(self, t: float) -> list[tuple[float, float, float]]:
        with self.lock:
            return [e for e in self.entries if e[0] >= t]


class CdrRobot:
    def __init__(self, session: zenoh.Session, world: World, start: Pose2D, *, codec: RosCodec | None = None,
                 camera: CameraModel | None = None, rate_hz: float = 20.0, camera_rate_hz: float = 10.0,
                 noise: float = 0.05, seed: int = 0, cmd_timeout_s: float = 0.5, segmentation: bool = True) -> None:
        self.session = session
        self.world = world
        self.pose = start
        self.codec = codec or RosCodec()
        self.camera = camera or CameraModel()
        self.renderer = Renderer(world, self.camera)
        self.rate_hz, self.camera_rate_hz = rate_hz, camera_rate_hz
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.cmd_timeout_s = cmd_timeout_s
        self.segmentation = segmentation
        self.commands = CommandLog()
        self.collisions = 0
        self._cmd = (0.0, 0.0, -math.inf)  # linear, angular, when it came
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        key = self.codec.key
        self._pub = {name: session.declare_publisher(key(topic, msgtype)) for name, topic, msgtype in (
            ("rgb", "/camera/color/image_raw", IMAGE), ("depth", "/camera/depth/image_rect_raw", IMAGE),
            ("info", "/camera/color/camera_info", CAMERA_INFO), ("odom", "/odom", ODOMETRY),
            ("seg", "/segmentation/instances", IMAGE), ("labels", "/segmentation/labels", STRING))}
        self._sub = session.declare_subscriber(key("/cmd_vel", TWIST), self._on_cmd_vel)

    # ------------------------------------------------------------------ commands in

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        try:
            message = self.codec.decode(sample.payload.to_bytes(), TWIST)
        except RosDecodeError:
            return
        linear, angular = float(message.linear.x), float(message.angular.z)
        self.commands.add(linear, angular)
        self._cmd = (linear, angular, time.monotonic())

    # ------------------------------------------------------------------ running

    def start(self) -> "CdrRobot":
        self._thread = threading.Thread(target=self._run, name="cdr-robot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._sub.undeclare()
        for publisher in self._pub.values():
            publisher.undeclare()

    def _run(self) -> None:
        dt = 1.0 / self.rate_hz
        next_camera = 0.0
        while not self._stop.is_set():
            started = time.monotonic()
            self._integrate(dt, started)
            stamp = time.time()
            self._publish_odometry(stamp)
            if started >= next_camera:
                self._publish_camera(stamp)
                next_camera = started + 1.0 / self.camera_rate_hz
            self._stop.wait(max(0.0, dt - (time.monotonic() - started)))

    def _integrate(self, dt: float, now: float) -> None:
        linear, angular, at = self._cmd
        if now - at > self.cmd_timeout_s:  # the base's own watchdog
            linear = angular = 0.0
        linear *= 1.0 + self.noise * float(self.rng.standard_normal())
        angular *= 1.0 + self.noise * float(self.rng.standard_normal())
        pose = self.pose
        yaw = wrap_angle(pose.yaw_rad + angular * dt)
        distance = linear * dt
        steps = max(1, int(math.ceil(abs(distance) / MOTION_SUBSTEP_M)))
        x, y = pose.x_m, pose.y_m
        for _ in range(steps):
            nx, ny = x + distance / steps * math.cos(yaw), y + distance / steps * math.sin(yaw)
            if not self.world.is_navigable_point(nx, ny):
                self.collisions += 1
                break
            x, y = nx, ny
        self.pose = Pose2D(x, y, yaw)

    # ------------------------------------------------------------------ what the drivers publish

    def _put(self, name: str, message) -> None:
        self._pub[name].put(self.codec.encode(message))

    def _publish_odometry(self, stamp: float) -> None:
        t, pose = self.codec.types, self.pose
        covariance = np.zeros(36)
        vector = t["geometry_msgs/msg/Vector3"]
        odometry = t[ODOMETRY](
            header=header(self.codec, stamp, "odom"), child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=t["geometry_msgs/msg/Pose"](
                position=point(self.codec, pose.x_m, pose.y_m), orientation=quaternion(self.codec, pose.yaw_rad)),
                                                           covariance=covariance),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t[TWIST](linear=vector(x=self._cmd[0], y=0.0, z=0.0), angular=vector(x=0.0, y=0.0,
                                                                                           z=self._cmd[1])),
                covariance=covariance))
        self._put("odom", odometry)

    def _publish_camera(self, stamp: float) -> None:
        frame = self.renderer.render(self.pose)
        camera = self.camera
        millimetres = np.clip(np.rint(frame.depth * 1000.0), 0, 65535).astype(np.uint16)
        self._put("rgb", image(self.codec, frame.rgb, "rgb8", stamp, "camera"))
        self._put("depth", image(self.codec, millimetres, "16UC1", stamp, "camera"))
        k = np.array([camera.focal_px, 0.0, camera.cx, 0.0, camera.focal_y_px, camera.cy, 0.0, 0.0, 1.0])
        p = np.array([camera.focal_px, 0.0, camera.cx, 0.0, 0.0, camera.focal_y_px, camera.cy, 0.0, 0.0, 0.0, 1.0,
                      0.0])
        t = self.codec.types
        roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        self._put("info", t[CAMERA_INFO](header=header(self.codec, stamp, "camera"), height=camera.height_px,
                                         width=camera.width_px, distortion_model="plumb_bob", d=np.zeros(5), k=k,
                                         r=np.eye(3).reshape(-1), p=p, binning_x=0, binning_y=0, roi=roi))
        if self.segmentation:
            ids = frame.semantic.astype(np.int32)
            visible = [int(i) for i in np.unique(ids) if i > 0]
            labels = {str(i): self.world.instances[i].category for i in visible}
            self._put("seg", image(self.codec, ids, "32SC1", stamp, "camera"))
            self._put("labels", t[STRING](data=json.dumps(labels)))
