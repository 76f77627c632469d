"""A whole stack in one process: the router and every service on threads, still talking over Zenoh.

The same service shells and runners as `python -m services.<name>`, each with its own Zenoh session
connected over loopback TCP to a router session in this process, so messages, validation and
timing paths are those of the deployed system; only process boundaries are gone. `lfg eval
--topology inproc` uses it to save the start-up and serialisation cost of six processes.
"""

from __future__ import annotations

import importlib
import os
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator

import zenoh

from lab.stack import ALL_SERVICES, StackError, free_endpoint
from services.llm.settings import LlmSettings
from shared.bus import open_router
from shared.config import (
    BusSettings,
    MappingSettings,
    PerceptionSettings,
    PlannerSettings,
    SimSettings,
)
from shared.runner import ServiceRunner

SERVICES = {  # name -> (module, shell class, settings class)
    "sim": ("services.sim.service", "SimService", SimSettings),
    "perception": ("services.perception.service", "PerceptionService", PerceptionSettings),
    "mapping": ("services.mapping.service", "MappingService", MappingSettings),
    "llm": ("services.llm.service", "LlmService", LlmSettings),
    "planner": ("services.planner.service", "PlannerService", PlannerSettings),
}


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Settings are read from the environment at construction: set it for that moment only."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@dataclass
class _Running:
    runner: ServiceRunner
    thread: threading.Thread
    error: list[BaseException] = field(default_factory=list)


class InprocStack:
    """Interface of `lab.stack.Stack` as far as the benchmark uses it: ensure, stop, ports, endpoint.

    Each service binds HTTP port 0 and `http_ports` is filled in from what it got once it is ready: a
    number picked in advance could be taken by another program before the service binds it.
    """

    def __init__(self, robot_id: str, env: dict[str, str] | None = None) -> None:
        self.robot_id = robot_id
        self.router_endpoint = free_endpoint()
        self.http_ports = {name: 0 for name in ALL_SERVICES}
        self.env = dict(env or {})
        self._router: zenoh.Session | None = None
        self._running: dict[str, _Running] = {}

    @classmethod
    def on_free_ports(cls, robot_id: str, env: dict[str, str] | None = None, **_ignored) -> "InprocStack":
        return cls(robot_id, env)

    def ensure(self, services: tuple[str, ...] = ALL_SERVICES, timeout_s: float = 60.0) -> list[str]:
        if self._router is None:
            self._router = self._open_router()
        started = []
        for name in services:
            if name not in self._running:
                self._start(name)
                started.append(name)
        deadline = time.monotonic() + timeout_s
        for name in services:
            running = self._running[name]
            while not running.runner.ready.wait(timeout=0.1):
                if running.error or not running.thread.is_alive():
                    raise StackError(f"{name} failed to start: {running.error[0] if running.error else 'exited'}")
                if time.monotonic() > deadline:
                    raise StackError(f"{name} not ready after {timeout_s:.0f} s")
            self.http_ports[name] = running.runner.http_port
        return started

    def _open_router(self, attempts: int = 3) -> zenoh.Session:
        """The router's port is picked before it is bound, so another program may take it in between."""
        for attempt in range(attempts):
            if attempt:
                self.router_endpoint = free_endpoint()
            try:
                return open_router([self.router_endpoint])
            except zenoh.ZError as exc:
                error = exc
        raise StackError(f"no router after {attempts} ports, the last {self.router_endpoint}: {error}")

    def _start(self, name: str) -> None:
        module, shell_name, settings_type = SERVICES[name]
        env = {**self.env, "LFG_ROBOT_ID": self.robot_id, "LFG_ROUTER": self.router_endpoint,
               f"LFG_{name.upper()}_HTTP_PORT": "0"}
        with _environment(env):  # constructors read settings too (the embedding model's, for one)
            bus = BusSettings()
            settings = settings_type()
            shell = getattr(importlib.import_module(module), shell_name)(settings)
        runner = ServiceRunner(shell, bus, settings.http_port)
        running = _Running(runner, threading.Thread())

        def run() -> None:
            try:
                runner.run()
            except BaseException as exc:  # recorded for ensure(); the thread must not die silently
                running.error.append(exc)

        running.thread = threading.Thread(target=run, name=f"inproc-{name}", daemon=True)
        self._running[name] = running
        running.thread.start()

    def stop(self, timeout_s: float = 10.0) -> None:
        for running in self._running.values():
            running.runner.stop()
        for running in self._running.values():
            running.thread.join(timeout=timeout_s)
        self._running.clear()
        if self._router is not None:
            self._router.close()
            self._router = None

    def __enter__(self) -> "InprocStack":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
