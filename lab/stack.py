"""Starting, joining and stopping a stack: the router and every service as separate processes."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from shared.bus import BusUnavailable, open_session, zenoh_config
from shared.config import DEFAULT_PORTS, DEFAULT_ROUTER_ENDPOINT, EXIT_PORT_IN_USE
from shared.keys import liveliness_pattern

log = logging.getLogger(__name__)

ROBOT_SERVICES = ("sim", "perception", "mapping", "planner")
LAPTOP_SERVICES = ("llm",)
ALL_SERVICES = ROBOT_SERVICES + LAPTOP_SERVICES
BRIDGE_SERVICES = ("ros2",)  # in place of the sim on a real robot
CONSOLE = "console"  # the live page, wherever a person watches from
PORT_RETRIES = 3  # restarts, per start-up, of the router and of the services whose free port was taken
REPO_ROOT = Path(__file__).resolve().parent.parent


class StackError(RuntimeError):
    """A stack that could not be started or did not become ready."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    """A loopback router endpoint on a port free now (another program may still take it first)."""
    return f"tcp/127.0.0.1:{free_port()}"


def router_reachable(endpoint: str, credentials: tuple[str, str] | None = None) -> bool:
    try:
        session = zenoh.open(zenoh_config("client", connect=[endpoint], connect_attempt_ms=500,
                                          credentials=credentials))
    except zenoh.ZError:
        return False
    session.close()
    return True


def alive_services(session: zenoh.Session, robot: str) -> set[str]:
    """Services whose liveliness token is visible now."""
    names = set()
    for reply in session.liveliness().get(liveliness_pattern(robot), timeout=2.0):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return names


@dataclass
class Stack:
    """Processes of one stack. `env` adds settings (LFG_*) to every child's environment, `service_env` to one
    service's (its Zenoh user, say); `credentials` log the stack's own sessions in to a router that asks.

    With `own_ports` (as `on_free_ports` makes it), a service that finds its REST port taken, or a router
    its listening port, is started again on another: a free port is picked before the child binds it,
    and another program may take it in between. Ports the user chose are never changed; the stack fails
    instead.
    """

    robot_id: str = "r1"
    router_endpoint: str = DEFAULT_ROUTER_ENDPOINT
    http_ports: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_PORTS))
    env: dict[str, str] = field(default_factory=dict)
    service_env: dict[str, dict[str, str]] = field(default_factory=dict)
    credentials: tuple[str, str] | None = None
    log_dir: Path | None = None
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    own_ports: bool = False

    @classmethod
    def on_free_ports(cls, robot_id: str, **kwargs) -> "Stack":
        """A stack on free loopback ports, so it cannot collide with one already running (tests, bench)."""
        return cls(robot_id=robot_id, router_endpoint=free_endpoint(),
                   http_ports={name: free_port() for name in (*ALL_SERVICES, *BRIDGE_SERVICES, CONSOLE)},
                   own_ports=True, **kwargs)

    def _child_env(self, service: str | None = None) -> dict[str, str]:
        env = dict(os.environ)
        env.update(self.env)
        env["LFG_ROBOT_ID"] = self.robot_id
        env["LFG_ROUTER"] = self.router_endpoint
        env["LFG_ROUTER_LISTEN"] = self.router_endpoint
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH", "")]))
        if service:
            env[f"LFG_{service.upper()}_HTTP_PORT"] = str(self.http_ports[service])
            env.update(self.service_env.get(service, {}))
        return env

    def _spawn(self, name: str, module: str, service: str | None = None) -> None:
        out = subprocess.DEVNULL
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "ab")
        self.processes[name] = subprocess.Popen(
            [sys.executable, "-m", module], env=self._child_env(service), stdout=out, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, cwd=str(REPO_ROOT), start_new_session=True)

    def start_router(self) -> None:
        self._spawn("router", "shared.router")

    def start_service(self, service: str) -> None:
        self._spawn(service, f"services.{service}", service)

    def ensure(self, services: tuple[str, ...] = ROBOT_SERVICES, timeout_s: float = 60.0) -> list[str]:
        """Start the router and whichever services are not already up; returns what it started."""
        started: list[str] = []
        if not router_reachable(self.router_endpoint, self.credentials):
            self._start_router(timeout_s)
            started.append("router")
        session = open_session([self.router_endpoint], timeout_s=timeout_s, credentials=self.credentials)
        try:
            missing = [s for s in services if s not in alive_services(session, self.robot_id)]
            for service in missing:
                self.start_service(service)
            started += missing
            self.wait_alive(session, services, timeout_s)
        finally:
            session.close()
        return started

    def _start_router(self, timeout_s: float) -> None:
        """Start the router and wait until it answers, so one that cannot listen is named, not waited for."""
        deadline = time.monotonic() + timeout_s
        moved = 0
        self.start_router()
        while not router_reachable(self.router_endpoint):
            code = self.processes["router"].poll()
            if code == EXIT_PORT_IN_USE and self.own_ports and moved < PORT_RETRIES:
                moved += 1
                log.warning("router port taken, starting it again on another", extra={"endpoint": self.router_endpoint})
                self.router_endpoint = free_endpoint()
                self.start_router()
            elif code is not None:
                raise StackError(self._exited("router", code))
            elif time.monotonic() > deadline:
                raise StackError(f"router not reachable at {self.router_endpoint} after {timeout_s:.0f} s")

    def _exited(self, name: str, code: int) -> str:
        return (f"{name} exited with code {code} during start-up"
                + (f" (log: {self.log_dir / (name + '.log')})" if self.log_dir else ""))

    def wait_alive(self, session: zenoh.Session, services: tuple[str, ...], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        moved = 0
        while True:
            up = alive_services(session, self.robot_id)
            if set(services) <= up:
                return
            for name, proc in list(self.processes.items()):
                if proc.poll() is None:
                    continue
                if (proc.returncode == EXIT_PORT_IN_USE and self.own_ports and name in self.http_ports
                        and moved < PORT_RETRIES):
                    moved += 1
                    log.warning("REST port taken, starting again on another",
                                extra={"service": name, "port": self.http_ports[name]})
                    self.http_ports[name] = free_port()
                    self.start_service(name)
                else:
                    raise StackError(self._exited(name, proc.returncode))
            if time.monotonic() > deadline:
                raise StackError(f"services not up after {timeout_s:.0f} s: {sorted(set(services) - up)}")
            time.sleep(0.2)

    def stop(self, timeout_s: float = 10.0) -> None:
        """SIGTERM services first and the router last, so services can say goodbye on the bus."""
        order = [n for n in self.processes if n != "router"] + (["router"] if "router" in self.processes else [])
        for name in order:
            proc = self.processes[name]
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for name in order:
            proc = self.processes[name]
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.processes.clear()

    def __enter__(self) -> "Stack":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def services_for(method_name: str, on_robot: bool = False) -> tuple[str, ...]:
    """The services a method needs: every robot service (on a real robot the bridge in place of the sim), plus
    the LLM service when it scores clusters."""
    from lab.methods import method

    robot = tuple(s for s in ROBOT_SERVICES if s != "sim") + BRIDGE_SERVICES if on_robot else ROBOT_SERVICES
    return robot + (LAPTOP_SERVICES if method(method_name).variant else ())


__all__ = ["Stack", "StackError", "BusUnavailable", "free_port", "free_endpoint", "alive_services",
           "services_for", "ROBOT_SERVICES", "LAPTOP_SERVICES", "ALL_SERVICES", "BRIDGE_SERVICES", "CONSOLE"]
