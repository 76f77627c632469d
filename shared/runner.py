"""The one service runner every service uses.

It opens the Zenoh session (waiting for the router), declares the liveliness token, decodes and
validates every input on the service's own loop thread, counts and logs what it rejects, and
serves the inspection API (FastAPI on uvicorn, same process): ``GET /healthz``, ``GET /state``
and ``GET /metrics`` (Prometheus text).
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from datetime import timedelta
from typing import Any, Callable

import uvicorn
import zenoh
import zenoh.ext
from fastapi import APIRouter, FastAPI, Response
from fastapi.responses import JSONResponse, PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest

from shared.bus import Envelope, Inbox, SequenceGaps, is_connected, open_session
from shared.config import EXIT_PORT_IN_USE, BusSettings
from shared.keys import ANY_ROBOT, KeyExprError, Stream, key_expr, liveliness_key, liveliness_pattern, robot_of
from shared.logs import OnceEvery
from shared.messages import DecodeError, Message, decode, encode, stream_types

log = logging.getLogger(__name__)

STATE_REFRESH_S = 0.2
# after SIGTERM/SIGINT a service whose loop is busy (a long load) is ended this many seconds later
STOP_GRACE_S = 5.0
# how often a subscriber of a recovered stream asks the publishers' caches for what it missed
RECOVERY_QUERY_PERIOD = timedelta(seconds=0.5)
_STREAM_TYPES = stream_types()


def checked(payload: bytes, key: str, message_type: type[Message], what: str, metrics: "ServiceMetrics",
            warn: OnceEvery) -> Message | str:
    """The message, or why it was rejected (counted and logged): bad bytes, or a robot id that is not the
    key's (a message for one robot must not act on another)."""
    try:
        message = decode(payload, message_type)
        if message.robot_id != robot_of(key):
            raise DecodeError("robot_mismatch", f"{message.robot_id!r} sent on {key}")
        return message
    except (DecodeError, KeyExprError) as exc:
        reason = getattr(exc, "reason", "bad_key")
        metrics.rejected.labels(what, reason).inc()
        if warn("reject", what, reason):
            log.warning("message rejected", extra={"stream": what, "reason": reason, "detail": str(exc)[:300],
                                                   "key": key})
        return f"{reason}: {exc}"


@dataclass(frozen=True)
class _Route:
    stream: Stream | None
    handler: Callable[..., Any]
    request_type: type[Message] | None = None  # queries only


class ServiceMetrics:
    """Counters every service has; a service adds its own through `registry`."""

    def __init__(self, service: str) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.received = Counter("lfg_messages_received_total", "Messages received", ["stream"], registry=r)
        self.rejected = Counter("lfg_messages_rejected_total", "Messages dropped as invalid",
                                ["stream", "reason"], registry=r)
        self.published = Counter("lfg_messages_published_total", "Messages published", ["stream"], registry=r)
        self.handler_errors = Counter("lfg_handler_errors_total", "Handler exceptions", ["stream"], registry=r)
        self.missing = Gauge("lfg_messages_missing", "Sequence numbers a publisher skipped that have not arrived "
                             "(yet: a recovered stream may deliver them late)", ["stream"], registry=r)
        self.lost = Counter("lfg_messages_lost_total", "Sequence numbers given up: their publisher started again "
                            "before they came", ["stream"], registry=r)
        self.inbox_dropped = Counter("lfg_inbox_dropped_total", "Inputs dropped: loop behind", registry=r)
        self.inbox_depth = Gauge("lfg_inbox_depth", "Inputs waiting for the loop", registry=r)
        self.handler_seconds = Histogram("lfg_handler_seconds", "Time spent handling one input", ["stream"],
                                         buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.5, 2),
                                         registry=r)
        Gauge("lfg_service_info", "Service identity", ["service"], registry=r).labels(service).set(1)


class ServiceContext:
    """What a service shell may do with the bus: declare inputs, publish, add REST routes."""

    def __init__(self, name: str, settings: BusSettings, session: zenoh.Session, metrics: ServiceMetrics,
                 inbox: Inbox) -> None:
        self.name = name
        self.settings = settings
        self.robot_id = settings.robot_id
        self.metrics = metrics
        self.registry = metrics.registry
        self.session = session
        self._inbox = inbox
        self._publishers: dict[tuple[str, Stream], Any] = {}  # zenoh.Publisher or zenoh.ext.AdvancedPublisher
        self._seq: dict[tuple[str, Stream], int] = {}  # per publisher: a gap in it is a lost message
        self._raw_publishers: dict[str, zenoh.Publisher] = {}
        self._warn = OnceEvery(100)
        self._declared: list[Any] = []
        self.routers: list[APIRouter] = []

    def subscribe(self, stream: Stream, handler: Callable[[Message], None], robot: str | None = None,
                  recovered: bool = True) -> None:
        """Decoded, validated messages of `stream` reach `handler` on the service's loop thread. A watcher that
        needs only what is live (the console) passes recovered=False: it never asks the caches for more."""
        key = key_expr(robot or self.robot_id, stream)
        route = _Route(stream, handler)

        def on_sample(sample: zenoh.Sample) -> None:  # Zenoh's thread: copy and hand off, nothing else
            self._inbox.put(Envelope("sample", str(sample.key_expr), sample.payload.to_bytes(),
                                     route=route, received_s=time.monotonic()))

        spec = stream.value
        if spec.cache and recovered:
            history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1) if spec.latched else None
            self._declared.append(zenoh.ext.declare_advanced_subscriber(
                self.session, key, on_sample, history=history,
                recovery=zenoh.ext.RecoveryConfig(periodic_queries=RECOVERY_QUERY_PERIOD)))
        else:
            self._declared.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_raw(self, key: str, handler: Callable[[bytes, str], None]) -> None:
        """The bytes of a key outside our contracts (a ROS 2 robot's topics), or that a service decodes only
        when it needs them, reach `handler(payload, key)` on the loop thread; decoding them, and refusing
        what does not decode, is the handler's work."""
        route = _Route(None, handler)

        def on_sample(sample: zenoh.Sample) -> None:
            self._inbox.put(Envelope("raw", str(sample.key_expr), sample.payload.to_bytes(), route=route,
                                     received_s=time.monotonic()))

        self._declared.append(self.session.declare_subscriber(key, on_sample))

    def decode(self, stream: Stream, key: str, payload: bytes) -> Message | None:
        """Bytes a service kept from `subscribe_raw` (to decode only the newest, say), decoded and checked as
        `subscribe` would have done; a rejection is counted and logged alike (None)."""
        message = checked(payload, key, _STREAM_TYPES[stream], stream.path, self.metrics, self._warn)
        return None if isinstance(message, str) else message

    def put_raw(self, key: str, payload: bytes) -> None:
        """Bytes on a key outside our contracts (velocity commands for a ROS 2 robot)."""
        publisher = self._raw_publishers.get(key)
        if publisher is None:
            publisher = self._raw_publishers[key] = self.session.declare_publisher(key)
        publisher.put(payload)

    def queryable(self, path: str, request_type: type[Message], handler: Callable[[Message], Message],
                  robot: str | None = None) -> None:
        """A request/reply endpoint. The request is decoded and checked like a stream's messages (its robot id
        must be the key's); `handler` runs on the loop thread and returns the reply message."""
        key = key_expr(robot or self.robot_id, path)
        route = _Route(None, handler, request_type)

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._inbox.put(Envelope("query", str(query.key_expr), payload, query=query, route=route,
                                     received_s=time.monotonic()))

        self._declared.append(self.session.declare_queryable(key, on_query))

    def publish(self, stream: Stream, message_type: type[Message], robot: str | None = None,
                **fields: Any) -> Message:
        """Build a message with the envelope filled in (robot, sequence number, time) and publish it."""
        robot = robot or self.robot_id
        expected = _STREAM_TYPES[stream]
        if message_type is not expected:
            raise TypeError(f"{stream.name} carries {expected.__name__}, not {message_type.__name__}")
        seq = self._seq[(robot, stream)] = self._seq.get((robot, stream), 0) + 1
        message = message_type(robot_id=robot, seq=seq, stamp_s=time.time(), **fields)
        publisher = self._publishers.get((robot, stream))
        if publisher is None:
            publisher = self._declare_publisher(robot, stream)
            self._publishers[(robot, stream)] = publisher
        publisher.put(encode(message))
        self.metrics.published.labels(stream.path).inc()
        return message

    def _declare_publisher(self, robot: str, stream: Stream) -> Any:
        key, spec = key_expr(robot, stream), stream.value
        if spec.cache:
            return zenoh.ext.declare_advanced_publisher(
                self.session, key, congestion_control=spec.congestion_control,
                cache=zenoh.ext.CacheConfig(max_samples=spec.cache), publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=RECOVERY_QUERY_PERIOD.total_seconds()))
        return self.session.declare_publisher(key, congestion_control=spec.congestion_control)

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run `fn` on the service's loop thread: how a worker thread hands results back (thread-safe)."""
        self._inbox.put_blocking(Envelope("call", "", b"", route=_Route(None, fn), received_s=time.monotonic()))

    def keep(self, entity: Any) -> None:
        """A Zenoh entity (subscriber, queryable) undeclared when the service closes."""
        self._declared.append(entity)

    def add_routes(self, router: APIRouter) -> None:
        self.routers.append(router)

    def close(self) -> None:
        for entity in self._declared + list(self._publishers.values()) + list(self._raw_publishers.values()):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass


class ServiceStartError(RuntimeError):
    """A service cannot start (a model file missing, a backend unreachable): it exits with this message."""


class PortInUse(ServiceStartError):
    """The REST port is taken."""


class ServiceShell(ABC):
    """A service's thin shell: it declares inputs in `setup` and keeps its state in itself."""

    name: str
    tick_interval_s: float = 0.05

    @abstractmethod
    def setup(self, ctx: ServiceContext) -> None: ...

    @abstractmethod
    def state(self) -> dict[str, Any]:
        """A JSON-able summary for GET /state; called on the loop thread."""

    def tick(self, now_s: float) -> None:
        """Periodic work on the loop thread (timeouts, realtime stepping)."""

    def expected_inputs(self) -> dict[Stream, float]:
        """The inputs that should be flowing now (an episode is running), each with the longest silence that
        is still healthy; one silent for longer makes /healthz answer 503 `input_silent`."""
        return {}

    def close(self) -> None:
        """Release what `setup` acquired (worker threads, servers, files); called once at the end."""


class ServiceRunner:
    def __init__(self, shell: ServiceShell, settings: BusSettings, http_port: int) -> None:
        self.shell = shell
        self.settings = settings
        self.http_port = http_port
        self.metrics = ServiceMetrics(shell.name)
        self.inbox = Inbox(on_drop=lambda _e: self.metrics.inbox_dropped.inc())
        self.stop_event = threading.Event()
        self.ready = threading.Event()
        self.started_s = time.time()
        self._state: dict[str, Any] = {}
        self._last_input_s: dict[Stream, float] = {}  # loop thread only
        self._gaps: dict[Stream, SequenceGaps] = {}  # loop thread only
        self._expected_since: dict[Stream, float] = {}
        self._silent: dict[str, float] = {}  # replaced whole by the loop thread, read by /healthz
        # the robot's services whose liveliness token is up: Zenoh's thread replaces it whole, /state reads it
        self._alive: frozenset[str] = frozenset()
        self._session: zenoh.Session | None = None
        self._http: uvicorn.Server | None = None
        self._warn = OnceEvery(100)

    # ------------------------------------------------------------------ HTTP

    def _app(self, ctx: ServiceContext) -> FastAPI:
        app = FastAPI(title=f"lfg {self.shell.name}", version="1")

        @app.get("/healthz", responses={503: {"description": "the bus is down (no router reachable), or an "
                                                           "input the service needs now has been silent too long"}})
        def healthz() -> JSONResponse:
            connected = self._session is not None and is_connected(self._session)
            silent = self._silent
            status = "bus_down" if not connected else "input_silent" if silent else "ok"
            body = {"status": status, "service": self.shell.name, "robot_id": self.settings.robot_id,
                    "bus_connected": connected, "silent_inputs_s": silent,
                    "uptime_s": round(time.time() - self.started_s, 3)}
            return JSONResponse(body, status_code=200 if status == "ok" else 503)

        @app.get("/state")
        def state() -> dict[str, Any]:
            return {**self._state, "services_alive": sorted(self._alive)}

        @app.get("/metrics", response_class=PlainTextResponse)  # the OpenAPI says text, as it is
        def metrics() -> Response:
            return Response(generate_latest(self.metrics.registry), media_type=CONTENT_TYPE_LATEST)

        for router in ctx.routers:
            app.include_router(router)
        return app

    def _bind_http(self) -> socket.socket:
        """Bind the REST port before anything else, so a port in use stops the start instead of leaving a
        service that is alive on the bus but has no API (uvicorn would only log it on its own thread).
        Port 0 takes any free port; `http_port` then holds the one the system gave."""
        host = self.settings.http_host
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        try:
            sock = socket.create_server((host, self.http_port), family=family)
        except OSError as exc:
            error = PortInUse if exc.errno == errno.EADDRINUSE else ServiceStartError
            raise error(f"cannot serve HTTP on {host}:{self.http_port}: {exc.strerror or exc}") from None
        self.http_port = sock.getsockname()[1]
        return sock

    def _serve_http(self, app: FastAPI, sock: socket.socket) -> None:
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off")
        self._http = uvicorn.Server(config)
        threading.Thread(target=self._http.run, kwargs={"sockets": [sock]}, name=f"{self.shell.name}-http",
                         daemon=True).start()

    # ------------------------------------------------------------------ loop

    def run(self) -> None:
        """Blocks until `stop()`; every input is handled on this thread."""
        http_socket = self._bind_http()
        try:
            self._run(http_socket)
        finally:
            if self._http is None:  # never handed to uvicorn, which otherwise closes it itself
                http_socket.close()

    def _run(self, http_socket: socket.socket) -> None:
        self._session = open_session(self.settings.router_endpoints, self.settings.connect_timeout_s,
                                     self.settings.zenoh_config_file, self.settings.credentials())
        ctx = ServiceContext(self.shell.name, self.settings, self._session, self.metrics, self.inbox)
        token = None
        try:
            ctx.keep(self._session.liveliness().declare_subscriber(
                liveliness_pattern(self.settings.robot_id), self._on_liveliness, history=True))
            self.shell.setup(ctx)
            # alive means ready: a service whose setup is slow (a model loading) is not counted as up before
            token = self._session.liveliness().declare_token(liveliness_key(self.settings.robot_id, self.shell.name))
            self._state = self.shell.state()
            self._serve_http(self._app(ctx), http_socket)
            log.info("service up", extra={"robot_id": self.settings.robot_id, "http_port": self.http_port,
                                          "router": self.settings.router})
            self.ready.set()
            self._loop()
        finally:
            if self._http:
                self._http.should_exit = True
            try:
                self.shell.close()
            except Exception:
                log.exception("shell close failed")
            ctx.close()
            if token is not None:
                token.undeclare()
            self._session.close()

    def stop(self) -> None:
        self.stop_event.set()

    def _on_liveliness(self, sample: zenoh.Sample) -> None:  # Zenoh's thread
        service = str(sample.key_expr).rsplit("/", 1)[-1]
        self._alive = self._alive | {service} if sample.kind == zenoh.SampleKind.PUT else self._alive - {service}

    def _loop(self) -> None:
        next_tick = time.monotonic()
        last_state = 0.0
        while not self.stop_event.is_set():
            envelope = self.inbox.get(timeout_s=max(0.0, min(self.shell.tick_interval_s, next_tick - time.monotonic())))
            if envelope is not None:  # guarded as a whole too: nothing one message does may end the loop
                self._guarded("dispatch", lambda: self._dispatch(envelope))
            now = time.monotonic()
            if now >= next_tick:
                self._guarded("tick", lambda: self.shell.tick(now))
                next_tick = now + self.shell.tick_interval_s
            if now - last_state >= STATE_REFRESH_S:
                self._guarded("state", self._refresh_state)
                last_state = now
            self.metrics.inbox_depth.set(self.inbox.depth())

    def _refresh_state(self) -> None:
        self._state = self.shell.state()
        now = time.monotonic()
        expected = self.shell.expected_inputs()
        self._expected_since = {s: self._expected_since.get(s, now) for s in expected}
        self._silent = {stream.path: round(silence, 1) for stream, limit in expected.items()
                        if (silence := now - max(self._last_input_s.get(stream, 0.0), self._expected_since[stream]))
                        > limit}

    def _guarded(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception:  # a bug in one handler must not kill the service; it is counted and logged
            self.metrics.handler_errors.labels(what).inc()
            if self._warn("error", what):
                log.exception("handler failed", extra={"where": what})

    def _dispatch(self, envelope: Envelope) -> None:
        route: _Route = envelope.route
        if envelope.kind == "call":
            self._guarded("call", route.handler)
            return
        if envelope.kind == "query":
            self._answer(envelope)
            return
        if envelope.kind == "raw":
            self.metrics.received.labels(envelope.key).inc()
            self._guarded(envelope.key, lambda: route.handler(envelope.payload, envelope.key))
            return
        stream = route.stream
        self.metrics.received.labels(stream.path).inc()
        self._last_input_s[stream] = envelope.received_s
        message = self._decode(envelope, _STREAM_TYPES[stream], stream.path)
        if isinstance(message, str):
            return
        self._count_gaps(stream, envelope.key, message.seq)
        started = time.perf_counter()
        self._guarded(stream.path, lambda: route.handler(message))
        self.metrics.handler_seconds.labels(stream.path).observe(time.perf_counter() - started)

    def _count_gaps(self, stream: Stream, key: str, seq: int) -> None:
        gaps = self._gaps.setdefault(stream, SequenceGaps())
        lost_before = gaps.lost
        gaps.see(key, seq)
        self.metrics.missing.labels(stream.path).set(gaps.missing())
        if gaps.lost > lost_before:
            self.metrics.lost.labels(stream.path).inc(gaps.lost - lost_before)

    def _decode(self, envelope: Envelope, message_type: type[Message], what: str) -> Message | str:
        return checked(envelope.payload, envelope.key, message_type, what, self.metrics, self._warn)

    def _answer(self, envelope: Envelope) -> None:
        query: zenoh.Query = envelope.query
        try:
            request = self._decode(envelope, envelope.route.request_type, "query")
            if isinstance(request, str):
                query.reply_err(request.encode())
                return
            query.reply(query.key_expr, encode(envelope.route.handler(request)))
        except DecodeError as exc:  # a handler's own refusal of a well-formed request
            self.metrics.rejected.labels("query", exc.reason).inc()
            query.reply_err(str(exc).encode())
        except Exception as exc:
            self.metrics.handler_errors.labels("query").inc()
            log.exception("query failed")
            query.reply_err(f"internal error: {exc}".encode())
        finally:
            query.drop()


def service_main(name: str, make_shell: Callable[[Any], ServiceShell], settings_type: type) -> None:
    """`python -m services.<name>`: read and validate settings, log as JSON, run until a signal."""
    from pydantic import ValidationError

    from shared.logs import configure_logging

    try:
        bus = BusSettings()
        configure_logging(name, bus.log_level)
        settings = settings_type()
        shell = make_shell(settings)
    except (ValidationError, ValueError, OSError) as exc:
        raise SystemExit(f"{name}: invalid configuration: {exc}") from None
    run_service(shell, bus, settings.http_port)


def _exit_now(service: str, signal_name: str) -> None:
    log.error("service did not stop in time; exiting", extra={"service": service, "signal": signal_name,
                                                               "grace_s": STOP_GRACE_S})
    logging.shutdown()
    os._exit(1)


def run_service(shell: ServiceShell, settings: BusSettings, http_port: int) -> None:
    """Entry point helper for `python -m services.<name>`: run until SIGINT/SIGTERM."""
    import signal

    runner = ServiceRunner(shell, settings, http_port)

    def on_signal(signum: int, _frame: Any) -> None:
        runner.stop()
        # the loop stops between two inputs; one input that keeps it busy must not keep the process alive
        watchdog = threading.Timer(STOP_GRACE_S, _exit_now, args=(shell.name, signal.Signals(signum).name))
        watchdog.daemon = True
        watchdog.start()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        runner.run()
    except ServiceStartError as exc:
        print(f"{shell.name}: cannot start: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_PORT_IN_USE if isinstance(exc, PortInUse) else 1) from None


__all__ = ["ServiceShell", "ServiceContext", "ServiceRunner", "ServiceStartError", "PortInUse", "run_service",
           "ANY_ROBOT"]
