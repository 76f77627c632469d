"""Console shell: every stream of one robot (or of every robot) in, a live page out (docs/console.md).

The loop thread folds messages into one view per robot (view.py) and, at most `LFG_CONSOLE_MAX_RATE_HZ`
times a second, turns a changed view into a JSON snapshot, replaced whole. Pages read snapshots: GET
/view, or /events (server-sent events), which sends the newest snapshot whenever it has changed and skips
those a slow page had no time for. Nothing a page does reaches the bus; the console subscribes without
recovery, so it never asks the publishers' caches for anything.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from importlib import resources
from typing import Any

import zenoh
from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import HTMLResponse, StreamingResponse
from prometheus_client import Counter

from shared.config import ConsoleSettings
from shared.keys import ANY_ROBOT, Stream, key_expr, liveliness_pattern, robot_of
from shared.runner import ServiceContext, ServiceShell

from .view import Views

log = logging.getLogger(__name__)

WATCHED = (Stream.TASK, Stream.DETECTIONS, Stream.MAP_SNAPSHOT, Stream.FRONTIERS, Stream.SUBGOAL, Stream.CLUSTERS,
           Stream.SCORES, Stream.GOAL_SIGHTING, Stream.STATUS, Stream.RESULT)
WATCHER_GRACE_S = 5.0  # a page that asked this recently still counts as watching
EVENT_POLL_S = 0.05  # how often an event stream looks for a newer snapshot
EVENT_KEEPALIVE_S = 10.0


class ConsoleService(ServiceShell):
    name = "console"

    def __init__(self, settings: ConsoleSettings) -> None:
        self.settings = settings
        self.views = Views()
        self.snapshots: dict[str, tuple[int, str]] = {}  # robot: (version, JSON); replaced whole by the loop
        self.sent_versions: dict[str, int] = {}
        self.last_snapshot_s: dict[str, float] = {}
        self.alive: dict[str, frozenset[str]] = {}  # robot: its services up; replaced whole by Zenoh's thread
        # robot: the key and bytes of its newest camera frame, decoded only when a snapshot is due
        self.pending_frames: dict[str, tuple[str, bytes]] = {}
        self.watching_until = 0.0  # monotonic time until which some page counts as watching
        self.page = resources.files("services.console").joinpath("console.html").read_text()

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.folded = Counter("lfg_console_messages_total", "Messages shown, by stream", ["stream"],
                              registry=ctx.registry)
        robot = self.settings.robots
        for stream in WATCHED:
            ctx.subscribe(stream, self._folder(stream), robot=robot, recovered=False)
        if self.settings.camera:
            ctx.subscribe_raw(key_expr(robot, Stream.FRAME), self._keep_frame)
        ctx.keep(ctx.session.liveliness().declare_subscriber(liveliness_pattern(robot), self._on_liveliness,
                                                             history=True))
        router = APIRouter()
        router.add_api_route("/", self.index, methods=["GET"], response_class=HTMLResponse)
        router.add_api_route("/robots", self.robots, methods=["GET"])
        router.add_api_route("/view", self.view, methods=["GET"])
        router.add_api_route("/events", self.events, methods=["GET"], response_class=StreamingResponse)
        ctx.add_routes(router)

    def _folder(self, stream: Stream) -> Any:
        def fold(message: Any) -> None:
            if self.views.fold(message.robot_id, message) is not None:
                self.folded.labels(stream.path).inc()
        return fold

    def _keep_frame(self, payload: bytes, key: str) -> None:
        self.pending_frames[robot_of(key)] = (key, payload)

    def _decode_frame(self, robot: str) -> None:
        key, payload = self.pending_frames.pop(robot, ("", b""))
        frame = self.ctx.decode(Stream.FRAME, key, payload) if payload else None
        if frame is not None:
            self._folder(Stream.FRAME)(frame)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:  # Zenoh's thread
        parts = str(sample.key_expr).split("/")  # lfg/<robot>/alive/<service>
        robot, service = parts[1], parts[-1]
        services = self.alive.get(robot, frozenset())
        services = services | {service} if sample.kind == zenoh.SampleKind.PUT else services - {service}
        self.alive = {**self.alive, robot: services}

    def tick(self, now_s: float) -> None:
        if now_s > self.watching_until:
            return  # nobody is watching: no frame is decoded and no snapshot drawn
        for robot in set(self.pending_frames) | set(self.views.views):
            if now_s - self.last_snapshot_s.get(robot, 0.0) < 1.0 / self.settings.max_rate_hz:
                continue
            self._decode_frame(robot)
            view = self.views.views.get(robot)
            if view is None or self.sent_versions.get(robot) == view.version:
                continue
            snapshot = view.snapshot(sorted(self.alive.get(robot, ())))
            self.snapshots = {**self.snapshots, robot: (view.version, json.dumps(snapshot))}
            self.sent_versions[robot] = view.version
            self.last_snapshot_s[robot] = now_s

    # ------------------------------------------------------------------ REST

    def index(self) -> HTMLResponse:
        return HTMLResponse(self.page)

    def robots(self) -> dict[str, Any]:
        """The robots seen on the bus, by their messages or by their services' liveliness."""
        return {"robots": sorted(set(self.snapshots) | {r for r, s in self.alive.items() if s})}

    def _watched(self) -> None:
        self.watching_until = time.monotonic() + WATCHER_GRACE_S  # a float replaced whole: safe across threads

    def _snapshot_of(self, robot: str | None) -> tuple[int, str] | None:
        if robot is None:
            robot = min(self.snapshots, default=None)
        return self.snapshots.get(robot) if robot is not None else None

    def view(self, robot: str | None = Query(None, max_length=64)) -> dict[str, Any]:
        """The newest snapshot of a robot (the first robot by name when none is given)."""
        self._watched()
        found = self._snapshot_of(robot)
        if found is None:
            raise HTTPException(404, f"no messages of robot {robot!r} yet" if robot else "no robot on the bus yet")
        return json.loads(found[1])

    async def events(self, robot: str | None = Query(None, max_length=64)) -> StreamingResponse:
        """Server-sent events: the newest snapshot each time it changes (one a slow page missed is skipped)."""
        async def stream():
            sent, quiet_since = None, time.monotonic()
            while True:
                self._watched()
                found = self._snapshot_of(robot)
                if found is not None and found[0] != sent:
                    sent, quiet_since = found[0], time.monotonic()
                    yield f"data: {found[1]}\n\n"
                elif time.monotonic() - quiet_since > EVENT_KEEPALIVE_S:
                    quiet_since = time.monotonic()
                    yield ": keepalive\n\n"
                await asyncio.sleep(EVENT_POLL_S)
        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    def state(self) -> dict[str, Any]:
        return {"service": self.name, "watching": self.settings.robots if self.settings.robots != ANY_ROBOT
                else "every robot", "robots": sorted(self.views.views),
                "versions": {robot: view.version for robot, view in self.views.views.items()}}
