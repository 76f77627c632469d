"""ROS 2 bridge shell: a robot's camera, depth, CameraInfo and odometry in (CDR on bridge keys), frames and
segmentations out; actions in, velocity commands out (docs/robot.md).

One decision at a time, as in the sim's lockstep but on a robot that moves in its own time: once a
motion has ended and the robot has settled, the bridge sends one frame taken after it and waits for the
action that answers that frame. The action runs closed-loop on odometry (motion.py); velocity commands
go out at the control rate while an episode runs, zero whenever no motion does. No answer within the
action deadline: the robot holds still (counted as a halt) and a fresh frame goes out, so a planner
started again takes the episode up. STOP, the step limit, a new episode request and lost odometry stop
the robot at once.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from prometheus_client import Counter, Gauge

from shared.actions import Action
from shared.config import Ros2Settings
from shared.geometry import CameraModel, Pose2D
from shared.keys import EPISODE_CONTROL, Stream
from shared.messages import (
    ROBOT_WORLD,
    ActionCommand,
    CameraInfo,
    Clusters,
    ClusterScore,
    DecodeError,
    EpisodeRequest,
    EpisodeResult,
    EpisodeStarted,
    Frame,
    Frontiers,
    MapGrid,
    Scores,
    Segmentation,
    Subgoal,
    Task,
    WirePose,
)
from shared.runner import ServiceContext, ServiceShell

from .codec import CAMERA_INFO, IMAGE, ODOMETRY, STRING, RosCodec, RosDecodeError
from .convert import (
    RosConversionError,
    camera_of,
    depth_of,
    instance_ids_of,
    labels_of,
    pose_of,
    pose_stamped,
    rgb_of,
    stamp_s,
    twist,
)
from .motion import ActionExecutor, MotionLimits
from .rviz import map_message, markers_message
from .sync import StampSync, SyncedFrame

log = logging.getLogger(__name__)

SENT_FRAMES_KEPT = 16  # frames a late segmentation may still be matched with
MAX_LABELS = 4096  # instance labels kept, the oldest forgotten first
STOP_BURST_S = 1.0  # zero velocity goes on this long after an episode ends


class RobotEpisodeError(DecodeError):
    """An episode request the bridge refuses (its reply says why)."""

    def __init__(self, detail: str) -> None:
        super().__init__("bad_request", detail)


@dataclass
class RobotEpisode:
    episode_id: str
    goal: str
    max_steps: int
    step: int = 0
    frame_id: int = -1  # the last frame sent
    awaiting: int | None = None  # the frame whose action is awaited
    frame_sent_s: float = 0.0
    motion_ended_s: float = 0.0  # our clock
    motion_ended_stamp_s: float = -math.inf  # the robot's clock: frames must be taken after this
    path_length_m: float = 0.0
    halted: bool = False


class Ros2Bridge(ServiceShell):
    name = "ros2"

    def __init__(self, settings: Ros2Settings) -> None:
        self.settings = settings
        self.tick_interval_s = 1.0 / settings.control_rate_hz
        self.codec = RosCodec(settings.distro, settings.key_style, settings.namespace, settings.domain_id)
        self.sync = StampSync(settings.sync_slop_s)
        self.executor = ActionExecutor(MotionLimits(
            forward_step_m=settings.forward_step_m, turn_deg=settings.turn_deg,
            max_linear_mps=settings.max_linear_mps, max_angular_rps=settings.max_angular_rps,
            action_timeout_s=settings.action_timeout_s))
        self.camera: CameraModel | None = None
        self.segmentations: deque[tuple[float, np.ndarray]] = deque(maxlen=8)
        self.labels: dict[int, str] = {}
        self.sent_frames: deque[tuple[int, float, float]] = deque(maxlen=SENT_FRAMES_KEPT)  # id, stamp, scale
        self.segmented: set[int] = set()
        self.episode: RobotEpisode | None = None
        self.last_odom_s = -math.inf
        self.last_pose: Pose2D | None = None
        self.velocity = (0.0, 0.0)
        self.ended_s = -math.inf
        self.last_goal_pose: tuple[float, float] | None = None
        self.view: dict[str, Any] = {"frontiers": None, "clusters": None, "scores": {}}
        self.seen_s: dict[str, float] = {}

    # ------------------------------------------------------------------ wiring

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        r = ctx.registry
        self.rejected = Counter("lfg_ros2_rejected_total", "ROS messages refused", ["topic", "reason"], registry=r)
        self.actions = Counter("lfg_ros2_actions_total", "Actions taken, by outcome", ["action", "outcome"],
                               registry=r)
        self.halts = Counter("lfg_ros2_halts_total", "Times no action came within the deadline: the robot held "
                             "still and the frame was sent again", registry=r)
        self.frames_sent = Counter("lfg_ros2_frames_total", "Frames sent", registry=r)
        self.speed = Gauge("lfg_ros2_velocity", "The velocity command last sent", ["axis"], registry=r)
        s, topics = self.settings, self.settings.topics()
        inputs = {"rgb_topic": (IMAGE, self.on_rgb), "depth_topic": (IMAGE, self.on_depth),
                  "camera_info_topic": (CAMERA_INFO, self.on_camera_info), "odom_topic": (ODOMETRY, self.on_odom),
                  "segmentation_topic": (IMAGE, self.on_segmentation),
                  "segmentation_labels_topic": (STRING, self.on_labels)}
        for setting, (msgtype, handler) in inputs.items():
            if topics[setting]:
                ctx.subscribe_raw(self.codec.key(topics[setting], msgtype), self._ros_input(setting, msgtype, handler))
        ctx.subscribe(Stream.ACTION, self.on_action)
        ctx.queryable(EPISODE_CONTROL, EpisodeRequest, self.on_episode_request)
        if s.map_topic:
            ctx.subscribe(Stream.MAP_GRID, self.on_map)
        if s.markers_topic:
            ctx.subscribe(Stream.FRONTIERS, lambda m: self.view.update(frontiers=m))
            ctx.subscribe(Stream.CLUSTERS, lambda m: self.view.update(clusters=m))
            ctx.subscribe(Stream.SCORES, self.on_scores)
        if s.markers_topic or s.output == "goal_pose":
            ctx.subscribe(Stream.SUBGOAL, self.on_subgoal)

    def _ros_input(self, setting: str, msgtype: str, handler: Any) -> Any:
        topic = self.settings.topics()[setting]

        def on_bytes(payload: bytes, key: str) -> None:
            try:
                handler(self.codec.decode(payload, msgtype))
                self.seen_s[setting] = time.monotonic()
            except RosDecodeError:
                self.rejected.labels(topic, "not_cdr").inc()
            except RosConversionError as exc:
                self.rejected.labels(topic, "content").inc()
                log.warning("ROS message refused", extra={"topic": topic, "detail": str(exc)[:300]})
        return on_bytes

    def _put(self, topic: str, message: Any) -> None:
        self.ctx.put_raw(self.codec.key(topic, message.__msgtype__), self.codec.encode(message))

    # ------------------------------------------------------------------ robot inputs

    def on_rgb(self, image: Any) -> None:
        self.sync.rgb.add(stamp_s(image.header), rgb_of(image))

    def on_depth(self, image: Any) -> None:
        self.sync.depth.add(stamp_s(image.header), depth_of(image))

    def on_camera_info(self, info: Any) -> None:
        s = self.settings
        self.camera = camera_of(info, height_m=s.camera_height_m, min_depth_m=s.min_depth_m, max_depth_m=s.max_depth_m)

    def on_odom(self, odometry: Any) -> None:
        pose = pose_of(odometry)
        self.sync.odom.add(stamp_s(odometry.header), pose)
        if self.episode is not None and self.last_pose is not None:
            self.episode.path_length_m += self.last_pose.distance_to(pose)
        self.last_pose = pose
        self.last_odom_s = time.monotonic()

    def on_segmentation(self, image: Any) -> None:
        stamp = stamp_s(image.header)
        self.segmentations.append((stamp, instance_ids_of(image)))
        for frame_id, frame_stamp, scale in self.sent_frames:  # it may come after its frame went out
            if frame_id not in self.segmented and abs(frame_stamp - stamp) <= self.settings.sync_slop_s:
                self._send_segmentation(frame_id, frame_stamp, scale)

    def on_labels(self, message: Any) -> None:
        # the ids a segmentation node has named so far; a frame's labels may come just before or after it
        self.labels.update(labels_of(message))
        while len(self.labels) > MAX_LABELS:
            self.labels.pop(next(iter(self.labels)))

    # ------------------------------------------------------------------ episodes

    def on_episode_request(self, request: EpisodeRequest) -> EpisodeStarted:
        if request.world != ROBOT_WORLD:
            raise RobotEpisodeError(f"this is a real robot: ask for world {ROBOT_WORLD!r} and a goal_category, "
                                    f"not world {request.world!r}")
        if request.goal_category is None:
            raise RobotEpisodeError("a real robot's episode needs a goal_category (what to look for)")
        missing = [topic for setting, topic in self.settings.topics().items()
                   if setting in ("rgb_topic", "depth_topic", "camera_info_topic", "odom_topic")
                   and setting not in self.seen_s]
        if missing:
            raise RobotEpisodeError(f"nothing received yet on {', '.join(missing)} (is the ROS 2 bridge up and "
                                    "are the LFG_ROS2_*_TOPIC settings the robot's topics?)")
        if self.episode is not None:
            self._finish("aborted")
        now = time.monotonic()
        latest = self.sync.latest_odom()
        self.episode = RobotEpisode(f"robot-{int(time.time())}-{os.urandom(3).hex()}", request.goal_category,
                                    request.max_steps, motion_ended_s=now,
                                    motion_ended_stamp_s=latest[0] if latest else -math.inf)
        log.info("episode start", extra={"episode_id": self.episode.episode_id, "goal": request.goal_category})
        self.ctx.publish(Stream.TASK, Task, episode_id=self.episode.episode_id, goal_category=request.goal_category,
                         max_steps=request.max_steps)
        return EpisodeStarted(robot_id=self.ctx.robot_id, seq=0, stamp_s=time.time(),
                              episode_id=self.episode.episode_id, house=ROBOT_WORLD,
                              goal_category=request.goal_category, geodesic_start_m=None)

    def _finish(self, end_reason: str) -> None:
        ep, self.episode = self.episode, None
        self.executor.cancel()
        self._send_velocity(0.0, 0.0)
        self.ended_s = time.monotonic()
        log.info("episode end", extra={"episode_id": ep.episode_id, "end_reason": end_reason, "steps": ep.step})
        self.ctx.publish(Stream.RESULT, EpisodeResult, episode_id=ep.episode_id, house=ROBOT_WORLD,
                         goal_category=ep.goal, success=None, spl=None, soft_spl=None, dtg_m=None,
                         geodesic_start_m=None, steps=ep.step, path_length_m=ep.path_length_m, end_reason=end_reason)

    def expected_inputs(self) -> dict[Stream, float]:
        return {Stream.ACTION: self.settings.action_deadline_s} if self.episode is not None else {}

    # ------------------------------------------------------------------ actions and motion

    def on_action(self, command: ActionCommand) -> None:
        ep = self.episode
        if ep is None or command.episode_id != ep.episode_id:
            self.actions.labels(command.action.name, "other_episode").inc()
            return
        if command.action == Action.STOP:
            self.actions.labels("STOP", "done").inc()
            ep.step += 1
            self._finish("stop")
            return
        if self.settings.output == "goal_pose":  # Nav2 drives; only STOP matters
            return
        if command.frame_id != ep.awaiting or self.executor.busy:
            self.actions.labels(command.action.name, "stale").inc()
            return
        ep.awaiting, ep.halted = None, False
        if self.last_pose is None or not self._odometry_fresh(time.monotonic()):
            self._motion_ended(ep, command.action, "odometry_lost")
            return
        self.executor.start(command.action, self.last_pose, time.monotonic())

    def _odometry_fresh(self, now_s: float) -> bool:
        return now_s - self.last_odom_s <= self.settings.odom_timeout_s

    def _motion_ended(self, ep: RobotEpisode, action: Action, outcome: str) -> None:
        self.actions.labels(action.name, outcome).inc()
        ep.step += 1
        ep.motion_ended_s = time.monotonic()
        latest = self.sync.latest_odom()
        ep.motion_ended_stamp_s = latest[0] if latest else ep.motion_ended_stamp_s
        if ep.step >= ep.max_steps:
            self._finish("max_steps")

    def tick(self, now_s: float) -> None:
        linear = angular = 0.0
        ep = self.episode
        if self.executor.running is not None:
            action = self.executor.running.action
            if not self._odometry_fresh(now_s):  # no odometry, no closed loop: stop where it is
                self.executor.cancel()
                outcome = "odometry_lost"
            else:
                linear, angular, outcome = self.executor.command(self.last_pose, now_s)
            if outcome is not None and ep is not None:
                self._motion_ended(ep, action, outcome)
        # zero keeps going out while an episode runs, and for a moment after it; between episodes the bridge
        # is silent, so it never fights a joystick or another controller on cmd_vel
        if self.episode is not None or now_s - self.ended_s < STOP_BURST_S:
            self._send_velocity(linear, angular)
        if self.episode is not None and not self.executor.busy:
            self._next_frame(self.episode, now_s)

    def _send_velocity(self, linear_mps: float, angular_rps: float) -> None:
        self.velocity = (linear_mps, angular_rps)
        self.speed.labels("linear").set(linear_mps)
        self.speed.labels("angular").set(angular_rps)
        self._put(self.settings.cmd_vel_topic, twist(self.codec, linear_mps, angular_rps))

    # ------------------------------------------------------------------ frames out

    def _next_frame(self, ep: RobotEpisode, now_s: float) -> None:
        s = self.settings
        if s.output == "goal_pose":
            if now_s - ep.frame_sent_s >= 1.0 / s.goal_pose_rate_hz:
                self._send_frame(ep, self.sync.pop_frame(), now_s)
            return
        if ep.awaiting is not None:
            if now_s - ep.frame_sent_s <= s.action_deadline_s:
                return
            if not ep.halted:
                self.halts.inc()
                log.warning("no action came: holding still, sending a new frame",
                            extra={"episode_id": ep.episode_id, "frame_id": ep.awaiting})
            ep.halted, ep.awaiting = True, None
        if now_s - ep.motion_ended_s >= s.settle_s:
            self._send_frame(ep, self.sync.pop_frame(not_before_s=ep.motion_ended_stamp_s + s.settle_s), now_s)

    def _send_frame(self, ep: RobotEpisode, synced: SyncedFrame | None, now_s: float) -> None:
        if synced is None or self.camera is None:
            return
        camera, rgb, depth = self.camera, synced.rgb, synced.depth
        if rgb.shape[:2] != depth.shape or depth.shape != (camera.height_px, camera.width_px):
            self.rejected.labels(self.settings.depth_topic, "size_mismatch").inc()
            log.warning("colour, depth and CameraInfo sizes differ: use a depth topic registered to the colour "
                        "camera", extra={"rgb": rgb.shape[:2], "depth": depth.shape,
                                         "camera_info": (camera.height_px, camera.width_px)})
            return
        scale = 1.0
        width = self.settings.frame_width_px
        if width and camera.width_px > width:
            scale = width / camera.width_px
            camera = camera.scaled(scale)
            size = (camera.width_px, camera.height_px)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        ep.frame_id += 1
        ep.awaiting, ep.frame_sent_s = ep.frame_id, now_s
        self.sent_frames.append((ep.frame_id, synced.stamp_s, scale))
        self._send_segmentation(ep.frame_id, synced.stamp_s, scale)
        self.ctx.publish(Stream.FRAME, Frame, episode_id=ep.episode_id, frame_id=ep.frame_id, step=ep.step,
                         pose=WirePose.of(synced.pose), camera=CameraInfo.of(camera), rgb=rgb, depth=depth)
        self.frames_sent.inc()

    def _send_segmentation(self, frame_id: int, stamp: float, scale: float) -> None:
        ep = self.episode
        near = min(self.segmentations, key=lambda p: abs(p[0] - stamp), default=None)
        if ep is None or self.camera is None or near is None or abs(near[0] - stamp) > self.settings.sync_slop_s:
            return
        ids = near[1]
        camera = self.camera.scaled(scale) if scale != 1.0 else self.camera
        if ids.shape != (self.camera.height_px, self.camera.width_px):
            self.rejected.labels(self.settings.segmentation_topic, "size_mismatch").inc()
            return
        if scale != 1.0:
            ids = cv2.resize(ids, (camera.width_px, camera.height_px), interpolation=cv2.INTER_NEAREST)
        visible = {int(i) for i in np.unique(ids) if i}
        self.segmented.add(frame_id)
        self.segmented &= {f for f, _, _ in self.sent_frames}
        self.ctx.publish(Stream.SEGMENTATION, Segmentation, episode_id=ep.episode_id, frame_id=frame_id,
                         camera=CameraInfo.of(camera), instance_ids=ids,
                         labels={i: label for i, label in self.labels.items() if i in visible})

    # ------------------------------------------------------------------ what LFG thinks, for RViz

    def on_map(self, grid: MapGrid) -> None:
        self._put(self.settings.map_topic, map_message(self.codec, grid, time.time(), self.settings.map_frame))

    def on_scores(self, scores: Scores) -> None:
        self.view["scores"] = {score.key: score for score in scores.scores}

    def on_subgoal(self, subgoal: Subgoal) -> None:
        s = self.settings
        if s.markers_topic:
            frontiers: Frontiers | None = self.view["frontiers"]
            clusters: Clusters | None = self.view["clusters"]
            scores: dict[str, ClusterScore] = self.view["scores"]
            self._put(s.markers_topic, markers_message(self.codec, frontiers, clusters, scores, subgoal, time.time(),
                                                       s.map_frame))
        target = (subgoal.target_x_m, subgoal.target_y_m)
        if s.output == "goal_pose" and None not in target and target != self.last_goal_pose:
            self.last_goal_pose = target
            pose = self.last_pose or Pose2D(0.0, 0.0, 0.0)
            yaw = math.atan2(target[1] - pose.y_m, target[0] - pose.x_m)
            self._put(s.goal_pose_topic, pose_stamped(self.codec, *target, yaw, time.time(), s.map_frame))

    # ------------------------------------------------------------------ inspection

    def state(self) -> dict[str, Any]:
        now = time.monotonic()
        ep = self.episode
        episode = {"running": False} if ep is None else {
            "running": True, "episode_id": ep.episode_id, "goal": ep.goal, "step": ep.step, "frame_id": ep.frame_id,
            "awaiting_action_for": ep.awaiting, "halted": ep.halted, "moving": self.executor.busy,
            "path_length_m": round(ep.path_length_m, 3)}
        return {"service": self.name, "output": self.settings.output, "key_style": self.settings.key_style,
                "episode": episode, "velocity": {"linear_mps": self.velocity[0], "angular_rps": self.velocity[1]},
                "pose": WirePose.of(self.last_pose).model_dump() if self.last_pose else None,
                "inputs_age_s": {self.settings.topics()[k]: round(now - t, 2) for k, t in self.seen_s.items()}}
