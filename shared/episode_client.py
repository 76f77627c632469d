"""Asking the sim for an episode over the bus and waiting for its verdict."""

from __future__ import annotations

import itertools
import queue
import time
from typing import Any

import zenoh

from shared.keys import EPISODE_CONTROL, Stream, key_expr
from shared.messages import (DecodeError, EpisodeRequest, EpisodeResult, EpisodeStarted, EpisodeStatus, decode,
                             encode)

_seq = itertools.count(1)


class EpisodeError(RuntimeError):
    """The sim refused the episode, or it did not finish in time."""


def start_episode(session: zenoh.Session, robot: str, timeout_s: float = 60.0, **request: Any) -> EpisodeStarted:
    message = EpisodeRequest(robot_id=robot, seq=next(_seq), stamp_s=time.time(), **request)
    replies = session.get(key_expr(robot, EPISODE_CONTROL), payload=encode(message), timeout=timeout_s)
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), EpisodeStarted)
        raise EpisodeError(f"sim refused the episode: {reply.err.payload.to_bytes().decode(errors='replace')}")
    raise EpisodeError("no sim answered the episode request (is the sim service up?)")


def run_episode(session: zenoh.Session, robot: str, timeout_s: float = 900.0, **request: Any
                ) -> tuple[EpisodeStarted, EpisodeResult, dict[str, Any]]:
    """Start an episode and block until its result; also returns what the status stream said."""
    results: queue.Queue[bytes] = queue.Queue()
    statuses: list[bytes] = []
    result_sub = session.declare_subscriber(key_expr(robot, Stream.RESULT),
                                            lambda s: results.put(s.payload.to_bytes()))
    status_sub = session.declare_subscriber(key_expr(robot, Stream.STATUS),
                                            lambda s: statuses.append(s.payload.to_bytes()))
    try:
        started = start_episode(session, robot, **request)
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise EpisodeError(f"episode {started.episode_id} did not finish within {timeout_s:.0f} s")
            try:
                payload = results.get(timeout=min(remaining, 1.0))
            except queue.Empty:
                continue
            try:
                result = decode(payload, EpisodeResult)
            except DecodeError:
                continue
            if result.episode_id == started.episode_id:
                break
        last_status: dict[str, Any] = {}
        for payload in reversed(statuses):
            try:
                status = decode(payload, EpisodeStatus)
            except DecodeError:
                continue
            if status.episode_id == started.episode_id:
                last_status = {"planner_outcome": status.outcome, "planner_steps": status.steps}
                break
        return started, result, last_status
    finally:
        result_sub.undeclare()
        status_sub.undeclare()
