"""Asking the sim for an episode over the bus and waiting for its verdict."""

from __future__ import annotations

import itertools
import queue
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from shared.keys import EPISODE_CONTROL, LLM_USAGE, Stream, key_expr
from shared.messages import (
    Clusters,
    DecodeError,
    EpisodeRequest,
    EpisodeResult,
    EpisodeStarted,
    EpisodeStatus,
    Frontiers,
    LlmUsage,
    LlmUsageQuery,
    MapGrid,
    Scores,
    Subgoal,
    decode,
    encode,
)

if TYPE_CHECKING:
    import numpy as np

_seq = itertools.count(1)


class EpisodeError(RuntimeError):
    """The sim refused the episode, or it did not finish in time."""


class EpisodeRefused(EpisodeError):
    """The sim answered that it cannot run this episode (no such house, no goal it can see, ...): `reason`."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"sim refused the episode: {reason}")
        self.reason = reason


def start_episode(session: zenoh.Session, robot: str, timeout_s: float = 60.0, **request: Any) -> EpisodeStarted:
    message = EpisodeRequest(robot_id=robot, seq=next(_seq), stamp_s=time.time(), **request)
    replies = session.get(key_expr(robot, EPISODE_CONTROL), payload=encode(message), timeout=timeout_s)
    for reply in replies:
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes(), EpisodeStarted)
        raise EpisodeRefused(reply.err.payload.to_bytes().decode(errors="replace"))
    raise EpisodeError("no sim answered the episode request (is the sim service up?)")


def llm_usage(session: zenoh.Session, robot: str, episode_id: str, timeout_s: float = 2.0) -> LlmUsage | None:
    """What the LLM service spent on an episode; None when no LLM service answers (FBE runs without one)."""
    query = LlmUsageQuery(robot_id=robot, seq=next(_seq), stamp_s=time.time(), episode_id=episode_id)
    for reply in session.get(key_expr(robot, LLM_USAGE), payload=encode(query), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return decode(reply.ok.payload.to_bytes(), LlmUsage)
            except DecodeError:
                return None
    return None


class EpisodeRecorder:
    """Keeps what is needed to draw an episode afterwards: the last map and frontiers, every pose."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.last_grid: bytes | None = None
        self.last_frontiers: bytes | None = None
        self.subgoals: list[bytes] = []
        self.last_clusters: bytes | None = None
        self.scores: dict[str, tuple[float, float]] = {}
        self._subs = [
            session.declare_subscriber(key_expr(robot, Stream.CLUSTERS),
                                       lambda s: setattr(self, "last_clusters", s.payload.to_bytes())),
            session.declare_subscriber(key_expr(robot, Stream.SCORES), self._on_scores),
            session.declare_subscriber(key_expr(robot, Stream.MAP_GRID), self._on_grid),
            session.declare_subscriber(key_expr(robot, Stream.FRONTIERS), self._on_frontiers),
            session.declare_subscriber(key_expr(robot, Stream.SUBGOAL),
                                       lambda s: self.subgoals.append(s.payload.to_bytes())),
        ]
        self.poses: list[tuple[float, float]] = []

    def _on_grid(self, sample: zenoh.Sample) -> None:
        self.last_grid = sample.payload.to_bytes()
        try:
            pose = decode(self.last_grid, MapGrid).pose
        except DecodeError:
            return
        self.poses.append((pose.x_m, pose.y_m))

    def _on_frontiers(self, sample: zenoh.Sample) -> None:
        self.last_frontiers = sample.payload.to_bytes()

    def _on_scores(self, sample: zenoh.Sample) -> None:
        try:
            scores = decode(sample.payload.to_bytes(), Scores)
        except DecodeError:
            return
        self.scores = {**self.scores, **{s.key: (s.pos, s.neg) for s in scores.scores}}

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()

    def draw(self, out_png: Path, title: str = "", goal_xy: np.ndarray | None = None) -> Path | None:
        from lab.plots import draw_episode_map

        if self.last_grid is None:
            return None
        frontiers = decode(self.last_frontiers, Frontiers) if self.last_frontiers else None
        subgoals = []
        for payload in self.subgoals:
            try:
                subgoals.append(decode(payload, Subgoal))
            except DecodeError:
                continue
        clusters = decode(self.last_clusters, Clusters) if self.last_clusters else None
        return draw_episode_map(decode(self.last_grid, MapGrid), frontiers, subgoals, self.poses, out_png, title,
                                goal_xy=goal_xy, clusters=clusters, scores=self.scores)


def _latest_status(statuses: list[bytes], episode_id: str) -> EpisodeStatus | None:
    for payload in reversed(statuses):
        try:
            status = decode(payload, EpisodeStatus)
        except DecodeError:
            continue
        if status.episode_id == episode_id:
            return status
    return None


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
        # the planner's last status may trail the sim's verdict by a moment
        status_deadline = time.monotonic() + 1.0
        status = _latest_status(statuses, started.episode_id)
        while (status is None or status.steps < result.steps) and time.monotonic() < status_deadline:
            time.sleep(0.02)
            status = _latest_status(statuses, started.episode_id)
        last_status: dict[str, Any] = {"llm_requests": 0, "llm_tokens": 0}
        if status:
            last_status.update(planner_outcome=status.outcome, planner_steps=status.steps,
                               llm_requests_used=status.llm_requests, llm_tokens_used=status.llm_tokens,
                               turn_backs=status.turn_backs,
                               language_misses=status.language_misses, timed_out_steps=status.timed_out_steps,
                               timed_out_by=dict(status.timed_out_by))
        usage = llm_usage(session, robot, started.episode_id)
        if usage is not None:
            last_status.update(llm_requests=usage.requests, llm_tokens=usage.tokens,
                               llm_prompt_tokens=usage.prompt_tokens,
                               llm_completion_tokens=usage.tokens - usage.prompt_tokens,
                               llm_sets_scored=usage.sets_scored, llm_cache_hits=usage.sets_cached,
                               llm_sets_cancelled=usage.sets_cancelled)
        return started, result, last_status
    finally:
        result_sub.undeclare()
        status_sub.undeclare()
