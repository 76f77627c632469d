"""Key expressions of the bus (docs/architecture.md, "Streams and keys"), built by one function from a robot id
and a stream."""

from __future__ import annotations

import re
from enum import Enum
from typing import NamedTuple

import zenoh

KEY_ROOT = "lfg"
ANY_ROBOT = "*"
# A chunk is what lies between slashes; Zenoh reserves *, $, #, ? and empty chunks have no meaning here.
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class KeyExprError(ValueError):
    """A robot id, stream or service name that cannot be part of a key expression."""


class StreamSpec(NamedTuple):
    path: str
    # BLOCK for payloads that must not be dropped under load (frames, maps); DROP for telemetry.
    congestion_control: zenoh.CongestionControl
    # recovered: the publisher keeps its last `cache` messages, and a subscriber that missed some (the router
    # restarted, a link was cut) asks for them again: Zenoh's advanced publisher and subscriber
    cache: int = 0
    # latched: a subscriber that joins later (a service started again) gets the last message at once
    latched: bool = False


_BLOCK = zenoh.CongestionControl.BLOCK
_DROP = zenoh.CongestionControl.DROP
RECOVERY_CACHE = 64  # messages per publisher: at 10 Hz, outages of several seconds (frames are ~150 kB)


def _reliable(path: str, latched: bool = False) -> StreamSpec:
    return StreamSpec(path, _BLOCK, RECOVERY_CACHE, latched)


class Stream(Enum):
    """Every pub/sub stream of the system; a typo in a stream name fails at import, not at run time."""

    FRAME = _reliable("sensors/frame")
    SEGMENTATION = _reliable("sensors/segmentation")
    TASK = _reliable("episode/task", latched=True)
    DETECTIONS = _reliable("perception/detections")
    MAP_GRID = _reliable("map/grid")
    MAP_SNAPSHOT = _reliable("map/snapshot")
    FRONTIERS = _reliable("map/frontiers")
    CLUSTERS = _reliable("map/clusters")
    GOAL_SIGHTING = _reliable("map/goal")
    SCORES = _reliable("llm/scores")
    ACTION = _reliable("cmd/action")
    SUBGOAL = StreamSpec("planner/subgoal", _DROP)
    STATUS = StreamSpec("episode/status", _DROP)
    RESULT = _reliable("episode/result")

    @property
    def path(self) -> str:
        return self.value.path


# Request/reply endpoints (Zenoh queryables), namespaced like streams.
EPISODE_CONTROL = "sim/episode"
LLM_USAGE = "llm/usage"  # query: LlmUsageQuery -> LlmUsage


def validate_chunk(name: str, what: str) -> str:
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise KeyExprError(f"{what} {name!r} is not a valid key chunk (letters, digits, '_', '.', '-'; 1-64 chars)")
    return name


_ROS_TOPIC = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")


def ros_topic(topic: str) -> str:
    """A ROS 2 topic name (absolute `/a/b` or relative `a/b`), as given; KeyExprError if it is not one."""
    if not isinstance(topic, str) or not _ROS_TOPIC.match(topic):
        raise KeyExprError(f"{topic!r} is not a ROS 2 topic name (letters, digits and _ between slashes)")
    return topic


def key_expr(robot: str, stream: Stream | str) -> str:
    """`lfg/<robot>/<stream>`; robot may be ANY_ROBOT to subscribe across a fleet."""
    if robot != ANY_ROBOT:
        validate_chunk(robot, "robot id")
    path = stream.path if isinstance(stream, Stream) else stream
    for chunk in path.split("/"):
        validate_chunk(chunk, "stream")
    return f"{KEY_ROOT}/{robot}/{path}"


def liveliness_key(robot: str, service: str) -> str:
    return key_expr(robot, f"alive/{validate_chunk(service, 'service name')}")


def liveliness_pattern(robot: str) -> str:
    """Matches the liveliness token of every service of a robot (of every robot: ANY_ROBOT)."""
    return f"{KEY_ROOT}/{robot if robot == ANY_ROBOT else validate_chunk(robot, 'robot id')}/alive/*"


def robot_of(key: str) -> str:
    """The robot chunk of a concrete key expression (`lfg/r1/...` -> `r1`)."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != KEY_ROOT:
        raise KeyExprError(f"key {key!r} is not under {KEY_ROOT}/<robot>/")
    return parts[1]


def stream_of(key: str) -> Stream:
    path = "/".join(str(key).split("/")[2:])
    for stream in Stream:
        if stream.path == path:
            return stream
    raise KeyExprError(f"key {key!r} names no known stream")
