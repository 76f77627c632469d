"""Zenoh helpers: sessions that wait for the router, per-stream publishers, and the hand-off from
Zenoh's callback threads to a service's own loop (docs/architecture.md, "The bus")."""

from __future__ import annotations

import json
import logging
import queue
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Generic, TypeVar

import zenoh

log = logging.getLogger(__name__)


class BusUnavailable(RuntimeError):
    """No router could be reached within the configured time."""


def zenoh_config(mode: str, connect: list[str] | None = None, listen: list[str] | None = None,
                 connect_attempt_ms: int = 1000, extra_file: Path | None = None,
                 credentials: tuple[str, str] | None = None) -> zenoh.Config:
    """A Zenoh config with explicit endpoints and multicast scouting off (it breaks inside containers)."""
    config = zenoh.Config.from_file(str(extra_file)) if extra_file else zenoh.Config()
    if credentials is not None:
        user, password = credentials
        config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if mode == "client":  # latched streams' caches order their samples by timestamp
        config.insert_json5("timestamping/enabled", "true")
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
        if mode == "client":
            config.insert_json5("connect/timeout_ms", str(connect_attempt_ms))
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    return config


def open_session(endpoints: list[str], timeout_s: float = 60.0, extra_file: Path | None = None,
                 credentials: tuple[str, str] | None = None) -> zenoh.Session:
    """Open a client session, retrying until a router answers: services may start before the router."""
    deadline = time.monotonic() + timeout_s
    attempt = 0
    while True:
        attempt += 1
        try:
            return zenoh.open(zenoh_config("client", connect=endpoints, extra_file=extra_file,
                                           credentials=credentials))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                # a router that refuses the login looks like no router to the client: name both
                login = (f" as user {credentials[0]!r}" if credentials else " without credentials")
                raise BusUnavailable(f"no Zenoh router at {endpoints} accepted a session{login} within "
                                     f"{timeout_s:.0f} s (none running, or it refused the login): {exc}") from exc
            if attempt % 10 == 0:  # every 5 s; a router that is just starting needs a moment
                log.warning("waiting for the Zenoh router", extra={"endpoints": endpoints, "attempt": attempt})
            time.sleep(min(0.5, max(0.0, deadline - time.monotonic())))


def open_router(listen: list[str], connect: list[str] | None = None) -> zenoh.Session:
    """A Python session in router mode is a real Zenoh router (docs/architecture.md, "The bus"); `connect` links
    it to other routers, which it keeps trying to reach."""
    return zenoh.open(zenoh_config("router", listen=listen, connect=connect or None))


def is_connected(session: zenoh.Session) -> bool:
    try:
        return len(list(session.info.routers_zid())) > 0
    except zenoh.ZError:
        return False


@dataclass(frozen=True)
class Envelope:
    """What a Zenoh callback hands to the service loop: raw bytes, decoded later on the loop's thread."""

    kind: str  # "sample", "raw" (bytes outside our contracts), "query" or "call" (work handed back from a worker)
    key: str
    payload: bytes
    query: Any = None
    route: Any = None
    received_s: float = 0.0


class Inbox:
    """Thread-safe hand-off from Zenoh callbacks (which must never block) to the service's loop.

    One FIFO for all inputs keeps their arrival order. When the loop falls behind and the inbox is
    full, the newest sample is dropped and counted rather than blocking Zenoh's thread.
    """

    def __init__(self, capacity: int = 1024, on_drop: Callable[[Envelope], None] | None = None) -> None:
        self._queue: queue.Queue[Envelope] = queue.Queue(maxsize=capacity)
        self._on_drop = on_drop

    def put(self, envelope: Envelope) -> None:
        try:
            self._queue.put_nowait(envelope)
        except queue.Full:
            if self._on_drop:
                self._on_drop(envelope)

    def put_blocking(self, envelope: Envelope) -> None:
        """For a service's own threads, whose hand-offs must not be lost (they may wait; Zenoh's may not)."""
        self._queue.put(envelope)

    def get(self, timeout_s: float) -> Envelope | None:
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def depth(self) -> int:
        return self._queue.qsize()


T = TypeVar("T")


class EarlyInputs(Generic[T]):
    """Inputs that overtook the start of their episode (they came by another route than the message that
    opens it), kept until it starts; only for the last few episodes, as one that never starts must not keep
    them forever."""

    def __init__(self, max_episodes: int) -> None:
        self.max_episodes = max_episodes
        self._held: dict[str, list[T]] = {}

    def keep(self, episode_id: str, item: T) -> None:
        self._held.setdefault(episode_id, []).append(item)
        while len(self._held) > self.max_episodes:  # the oldest episode first
            del self._held[next(iter(self._held))]

    def take(self, episode_id: str) -> list[T]:
        """What was kept for the episode, oldest first; nothing is kept for it afterwards."""
        return self._held.pop(episode_id, [])

    def __contains__(self, episode_id: object) -> bool:
        return episode_id in self._held

    def __len__(self) -> int:
        return len(self._held)


class SequenceGaps:
    """The sequence numbers each publisher skipped and that have not arrived since (a recovered stream
    delivers them late, or never: then they were lost).

    A publisher is known by its key; its numbers count up from 1. A number below the last one that was not
    missing means the publisher started again: what it still missed before is then given up as lost.
    At most `cap` missing numbers are kept per key; beyond that they are counted as lost at once.
    """

    def __init__(self, cap: int = 4096) -> None:
        self.cap = cap
        self._last: dict[str, int] = {}
        self._missing: dict[str, set[int]] = {}
        self.lost = 0

    def see(self, key: str, seq: int) -> None:
        last = self._last.get(key)
        missing = self._missing.setdefault(key, set())
        if last is None or seq == last + 1:
            self._last[key] = seq
        elif seq > last + 1:
            skipped = range(last + 1, seq)
            room = max(0, self.cap - len(missing))
            missing.update(skipped[:room])
            self.lost += max(0, len(skipped) - room)
            self._last[key] = seq
        elif seq in missing:
            missing.discard(seq)
        elif seq < last:  # a publisher started again
            self.lost += len(missing)
            missing.clear()
            self._last[key] = seq
        # seq == last: the same message again (a resend), nothing missed

    def missing(self, key: str | None = None) -> int:
        """Numbers skipped and not arrived, of one key or of all."""
        keys = [key] if key is not None else list(self._missing)
        return sum(len(self._missing.get(k, ())) for k in keys)
