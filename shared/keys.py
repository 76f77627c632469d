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
    # latched: the publisher keeps its last message and a subscriber that joins later (a restarted service)
    # gets it at once (Zenoh's advanced publisher/subscriber: a cache of one and history)
    latched: bool = False


_BLOCK = zenoh.CongestionControl.BLOCK
_DROP = zenoh.CongestionControl.DROP


class Stream(Enum):
    """Every pub/sub stream of the system; a typo in a stream name fails at import, not at run time."""

    FRAME = StreamSpec("sensors/frame", _BLOCK)
    TASK = StreamSpec("episode/task", _BLOCK, latched=True)
    DETECTIONS = StreamSpec("perception/detections", _BLOCK)
    MAP_GRID = StreamSpec("map/grid", _BLOCK)
    MAP_SNAPSHOT = StreamSpec("map/snapshot", _BLOCK)
    FRONTIERS = StreamSpec("map/frontiers", _BLOCK)
    CLUSTERS = StreamSpec("map/clusters", _BLOCK)
    GOAL_SIGHTING = StreamSpec("map/goal", _BLOCK)
    SCORES = StreamSpec("llm/scores", _BLOCK)
    ACTION = StreamSpec("cmd/action", _BLOCK)
    SUBGOAL = StreamSpec("planner/subgoal", _DROP)
    STATUS = StreamSpec("episode/status", _DROP)
    RESULT = StreamSpec("episode/result", _BLOCK)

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
    """Matches the liveliness token of every service of a robot."""
    return f"{KEY_ROOT}/{validate_chunk(robot, 'robot id')}/alive/*"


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
