"""Recordings of an episode, to watch and scrub afterwards and to play back onto the bus.

`Recorder` keeps every message of a robot's streams as it came (its bytes and when), and writes:

- ``.rrd`` for the rerun viewer (`rerun PATH.rrd`, offline): the map as an image with the path, the
  frontiers coloured by h(f), the clusters with pos/neg and the robot drawn on it in map pixels; the
  camera image with the detections' boxes; the chosen frontier's h and the model's answer time as
  scalars; all on the timeline ``step`` (the frame id) and on wall time;
- ``.mcap`` for Foxglove and ``ros2 bag``: ROS 2 messages in CDR with their ros2msg schemas (the map as
  nav_msgs/OccupancyGrid, frontiers, clusters and subgoal as visualization_msgs/MarkerArray, the camera as
  sensor_msgs/Image, the pose as geometry_msgs/PoseStamped), and every bus message as it was on the wire
  (channels ``lfg/<stream>``, msgpack), which `replay` publishes again.

Both need the optional extras (``pip install .[viz]``); nothing on the robot does.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import zenoh

from shared.keys import KeyExprError, Stream, key_expr, stream_of
from shared.messages import (
    Clusters,
    DecodeError,
    Detections,
    Frame,
    Frontiers,
    MapGrid,
    Message,
    Scores,
    Subgoal,
    decode,
    stream_types,
)

_STREAM_TYPES = stream_types()
RECORDED = tuple(_STREAM_TYPES)
RAW_ENCODING = "msgpack"
ROS_DISTRO = "jazzy"


class RecordingError(ValueError):
    """A recording path or file the recorder or replay cannot use."""


@dataclass(frozen=True)
class Entry:
    """One message as it was on the bus: when it came, on which key (and so stream), its bytes."""

    time_s: float
    key: str
    stream: Stream
    payload: bytes

    @cached_property
    def message(self) -> Message | None:
        """The message decoded, once for every recording written from it; None if it does not decode."""
        try:
            return decode(self.payload, _STREAM_TYPES[self.stream])
        except DecodeError:
            return None


class Recorder:
    """Every message of one robot's streams, kept from now until `stop`."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.entries: list[Entry] = []
        self._lock = threading.Lock()
        self._subscribers = [session.declare_subscriber(key_expr(robot, stream), self._keeper(stream))
                             for stream in RECORDED]

    def _keeper(self, stream: Stream):
        def keep(sample: zenoh.Sample) -> None:
            entry = Entry(time.time(), str(sample.key_expr), stream, sample.payload.to_bytes())
            with self._lock:
                self.entries.append(entry)
        return keep

    def stop(self) -> list[Entry]:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        with self._lock:
            return list(self.entries)


def write(entries: list[Entry], path: Path) -> dict[str, int]:
    """Write a recording by the path's suffix (.rrd or .mcap); returns what was written, by kind."""
    writers = {".rrd": write_rrd, ".mcap": write_mcap}
    if path.suffix not in writers:
        raise RecordingError(f"{path}: a recording is .rrd (rerun) or .mcap (Foxglove, ros2 bag)")
    path.parent.mkdir(parents=True, exist_ok=True)
    return writers[path.suffix](entries, path)


def _decoded(entries: list[Entry]):
    for entry in entries:
        if entry.message is not None:  # a recording draws what the services would have accepted
            yield entry, entry.message


# ---------------------------------------------------------------------------------------------- rerun

class _MapFrame:
    """World metres to the pixels of the map image on show (row 0 at the top: north up)."""

    def __init__(self, grid: MapGrid) -> None:
        self.spec = grid.grid.to_spec().window(grid.window_row, grid.window_col, *grid.occupancy.shape)

    def px(self, x: float, y: float) -> list[float]:
        s = self.spec
        return [(x - s.origin_x_m) / s.cell_m, (s.origin_y_m + s.rows * s.cell_m - y) / s.cell_m]


class _RrdWriter:
    """One message at a time into a rerun recording; what the map overlays need is kept between them."""

    def __init__(self, path: Path) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream("lfg-nav")
        self.rec.save(str(path))
        self.counts: dict[str, int] = {}
        self.frame: _MapFrame | None = None
        self.path_xy: list[tuple[float, float]] = []
        self.frontiers: Frontiers | None = None
        self.scores: dict[str, tuple[float, float]] = {}

    def log(self, entity: str, value: Any) -> None:
        self.rec.log(entity, value)
        self.counts[entity] = self.counts.get(entity, 0) + 1

    def add(self, entry: Entry, message: Any) -> None:
        self.rec.set_time("step", sequence=getattr(message, "frame_id", 0))
        self.rec.set_time("wall", timestamp=entry.time_s)
        handler = self.HANDLERS.get(type(message))
        if handler is not None:
            handler(self, message)

    def on_frame(self, frame: Frame) -> None:
        self.log("camera", self.rr.Image(frame.rgb))

    def on_detections(self, detections: Detections) -> None:
        if detections.detections:
            self.log("camera/detections", self.rr.Boxes2D(array=[d.box_xyxy for d in detections.detections],
                                                         array_format=self.rr.Box2DFormat.XYXY,
                                                         labels=[d.label for d in detections.detections]))

    def on_map(self, grid: MapGrid) -> None:
        from services.console.view import map_png

        rr, frame = self.rr, _MapFrame(grid)
        self.frame = frame
        self.log("map", rr.EncodedImage(contents=map_png(grid.occupancy), media_type="image/png"))
        self.path_xy.append((grid.pose.x_m, grid.pose.y_m))
        self.log("map/path", rr.LineStrips2D([[frame.px(x, y) for x, y in self.path_xy]], colors=[[224, 64, 251]]))
        self.log("map/robot", rr.Points2D([frame.px(grid.pose.x_m, grid.pose.y_m)], colors=[[255, 59, 59]],
                                          radii=[3.0]))

    def on_frontiers(self, frontiers: Frontiers) -> None:
        self.frontiers = frontiers

    def on_subgoal(self, subgoal: Subgoal) -> None:
        if subgoal.h is not None:
            self.log("h/chosen", self.rr.Scalars(subgoal.h))
        if self.frame is None or self.frontiers is None or not self.frontiers.frontiers:
            return
        h = {f.id: f.h for f in subgoal.frontier_h}
        lo, hi = (min(h.values()), max(h.values())) if h else (0.0, 1.0)
        listed = self.frontiers.frontiers
        colours = [[int(255 * (h[f.id] - lo) / (hi - lo or 1.0)), 80, 160] if f.id in h else [128, 128, 128]
                   for f in listed]
        self.log("map/frontiers", self.rr.Points2D(
            [self.frame.px(f.centroid_x_m, f.centroid_y_m) for f in listed], colors=colours, radii=[2.5],
            labels=[f"h {h[f.id]:.1f}" if f.id in h else "unreachable" for f in listed]))

    def on_scores(self, scores: Scores) -> None:
        self.scores.update({s.key: (s.pos, s.neg) for s in scores.scores})
        self.log("timing/scores_latency_s", self.rr.Scalars(scores.latency_s))

    def on_clusters(self, clusters: Clusters) -> None:
        if self.frame is None or not clusters.clusters:
            return
        labels = [", ".join(c.labels) + (" pos {:.2f} neg {:.2f}".format(*self.scores[c.key])
                                         if c.key in self.scores else "") for c in clusters.clusters]
        self.log("map/clusters", self.rr.Points2D([self.frame.px(c.center_x_m, c.center_y_m)
                                                   for c in clusters.clusters],
                                                  colors=[[255, 159, 28]], radii=[3.0], labels=labels))

    HANDLERS: dict[type, Any] = {}  # filled below, once the methods exist

    def close(self) -> dict[str, int]:
        self.rec.flush()
        self.rec.disconnect()
        return self.counts


_RrdWriter.HANDLERS = {Frame: _RrdWriter.on_frame, Detections: _RrdWriter.on_detections, MapGrid: _RrdWriter.on_map,
                       Frontiers: _RrdWriter.on_frontiers, Subgoal: _RrdWriter.on_subgoal,
                       Scores: _RrdWriter.on_scores, Clusters: _RrdWriter.on_clusters}


def write_rrd(entries: list[Entry], path: Path) -> dict[str, int]:
    writer = _RrdWriter(path)
    for entry, message in _decoded(entries):
        writer.add(entry, message)
    return writer.close()


# ---------------------------------------------------------------------------------------------- MCAP

class _McapWriter:
    """Bus messages and their ROS 2 renderings into one MCAP file (profile ros2)."""

    def __init__(self, f: Any) -> None:
        from mcap.writer import Writer

        from services.ros2.codec import RosCodec

        self.codec = RosCodec(ROS_DISTRO)
        self.writer = Writer(f)
        self.writer.start(profile="ros2", library="lfg-nav")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.frontiers: Frontiers | None = None
        self.clusters: Clusters | None = None
        self.scores: dict[str, Any] = {}

    def _channel(self, topic: str, encoding: str, msgtype: str | None) -> int:
        if topic not in self.channels:
            schema_id = 0  # the bus's own messages: msgpack, no schema
            if msgtype is not None:
                if msgtype not in self.schemas:
                    text, _ = self.codec.store.generate_msgdef(msgtype, ros_version=2)
                    self.schemas[msgtype] = self.writer.register_schema(name=msgtype, encoding="ros2msg",
                                                                        data=text.encode())
                schema_id = self.schemas[msgtype]
            self.channels[topic] = self.writer.register_channel(topic=topic, message_encoding=encoding,
                                                                schema_id=schema_id)
        return self.channels[topic]

    def put(self, topic: str, data: bytes, time_s: float, msgtype: str | None = None) -> None:
        ns = int(time_s * 1e9)
        encoding = RAW_ENCODING if msgtype is None else "cdr"
        self.writer.add_message(self._channel(topic, encoding, msgtype), log_time=ns, publish_time=ns, data=data,
                                sequence=sum(self.counts.values()))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def put_ros(self, topic: str, message: Any, time_s: float) -> None:
        self.put(topic, self.codec.encode(message), time_s, message.__msgtype__)

    def add(self, entry: Entry, message: Any) -> None:
        from services.ros2.convert import image, pose_stamped
        from services.ros2.rviz import map_message, markers_message

        c, t = self.codec, entry.time_s
        if isinstance(message, MapGrid):
            pose = message.pose
            self.put_ros("/lfg_nav/map", map_message(c, message, t, "odom"), t)
            self.put_ros("/lfg_nav/pose", pose_stamped(c, pose.x_m, pose.y_m, pose.yaw_rad, t, "odom"), t)
        elif isinstance(message, Frame):
            self.put_ros("/camera/image", image(c, message.rgb, "rgb8", t, "camera"), t)
        elif isinstance(message, Frontiers):
            self.frontiers = message
        elif isinstance(message, Clusters):
            self.clusters = message
        elif isinstance(message, Scores):
            self.scores.update({s.key: s for s in message.scores})
        elif isinstance(message, Subgoal):
            self.put_ros("/lfg_nav/markers", markers_message(c, self.frontiers, self.clusters, self.scores, message,
                                                             t, "odom"), t)

    def close(self) -> dict[str, int]:
        self.writer.finish()
        return self.counts


def write_mcap(entries: list[Entry], path: Path) -> dict[str, int]:
    with path.open("wb") as f:
        writer = _McapWriter(f)
        for entry in entries:  # the wire as it was, for replay: one channel per key
            writer.put(entry.key, entry.payload, entry.time_s)
        for entry, message in _decoded(entries):
            writer.add(entry, message)
        return writer.close()


# ---------------------------------------------------------------------------------------------- replay

def read_wire(path: Path) -> list[Entry]:
    """The bus messages of an .mcap recording, in the order they came."""
    from mcap.reader import make_reader

    if path.suffix != ".mcap" or not path.is_file():
        raise RecordingError(f"{path}: replay reads an .mcap recording (an .rrd keeps no bus messages)")
    entries = []
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding != RAW_ENCODING:
                continue
            try:
                stream = stream_of(channel.topic)
            except KeyExprError:
                continue
            entries.append(Entry(message.log_time / 1e9, channel.topic, stream, bytes(message.data)))
    return entries


def replay(session: zenoh.Session, entries: list[Entry], speed: float = 1.0,
           stop: threading.Event | None = None) -> int:
    """Publish a recording's messages on their own keys, in their order, `speed` times as fast as they came
    (0: as fast as possible); returns how many went out."""
    if not entries:
        return 0
    publishers = {key: session.declare_publisher(key) for key in {e.key for e in entries}}
    started, first = time.monotonic(), entries[0].time_s
    try:
        for sent, entry in enumerate(entries):
            if stop is not None and stop.is_set():
                return sent
            if speed > 0:
                delay = (entry.time_s - first) / speed - (time.monotonic() - started)
                if delay > 0:
                    time.sleep(delay)
            publishers[entry.key].put(entry.payload)
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
    return len(entries)
