"""A service whose REST port is taken stops at start with a clear error instead of running without its
API. A stack that picked the port itself starts it again on another; an in-process stack takes whatever
ports the system gives, so no other program can race it. The router's port is handled the same way."""

from __future__ import annotations

import socket

import httpx
import pytest

from lab.inproc import InprocStack
from lab.stack import ALL_SERVICES, Stack, StackError, free_port
from shared.config import EXIT_PORT_IN_USE, BusSettings
from shared.runner import PortInUse, ServiceRunner, ServiceShell

pytestmark = pytest.mark.integration


class _Idle(ServiceShell):
    name = "idle"

    def setup(self, ctx) -> None:
        self.set_up = True

    def state(self) -> dict:
        return {}


@pytest.fixture()
def taken_port():
    with socket.create_server(("127.0.0.1", 0)) as holder:
        yield holder.getsockname()[1]


def test_a_runner_whose_port_is_taken_raises_before_it_touches_the_bus_or_the_shell(taken_port):
    shell = _Idle()
    # no router listens on this endpoint: a runner that got as far as the bus would wait for it, not raise
    settings = BusSettings(router="tcp/127.0.0.1:9", connect_timeout_s=30)
    runner = ServiceRunner(shell, settings, taken_port)
    with pytest.raises(PortInUse, match=f"127.0.0.1:{taken_port}.*in use"):
        runner.run()
    assert not runner.ready.is_set() and not hasattr(shell, "set_up")


def test_a_service_process_on_a_port_the_user_chose_and_found_taken_exits_and_the_stack_names_it(
        tmp_path, taken_port):
    stack = Stack("port1", router_endpoint=f"tcp/127.0.0.1:{free_port()}", http_ports={"sim": taken_port},
                  log_dir=tmp_path)
    with stack:
        with pytest.raises(StackError, match=f"sim exited with code {EXIT_PORT_IN_USE}"):
            stack.ensure(("sim",), timeout_s=60)
    assert stack.http_ports["sim"] == taken_port  # a chosen port is never changed behind the user's back
    log = (tmp_path / "sim.log").read_text()
    assert f"cannot serve HTTP on 127.0.0.1:{taken_port}" in log, log[-2000:]


def test_a_stack_on_free_ports_starts_a_service_again_when_its_port_was_taken_in_the_meantime(
        tmp_path, taken_port):
    stack = Stack.on_free_ports("port4", log_dir=tmp_path)
    stack.http_ports["sim"] = taken_port  # as if another program had bound it after the stack picked it
    with stack:
        stack.ensure(("sim",), timeout_s=60)
        port = stack.http_ports["sim"]
        assert port != taken_port
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).json()["service"] == "sim"
    assert "cannot serve HTTP" in (tmp_path / "sim.log").read_text()


def test_an_inproc_stack_serves_every_api_on_the_port_it_reports():
    with InprocStack("port2", {"LFG_LLM_VARIANT": "random", "LFG_LLM_CACHE_PATH": ""}) as stack:
        stack.ensure(ALL_SERVICES, timeout_s=60)
        ports = stack.http_ports
        assert len(set(ports.values())) == len(ALL_SERVICES) and 0 not in ports.values()
        for name, port in ports.items():
            health = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).json()
            assert health["service"] == name and health["bus_connected"], health


def test_an_inproc_stack_moves_its_router_off_a_port_that_was_taken_after_it_was_picked(taken_port):
    with InprocStack("port3", {}) as stack:
        stack.router_endpoint = f"tcp/127.0.0.1:{taken_port}"
        stack.ensure(("sim",), timeout_s=60)
        assert stack.router_endpoint != f"tcp/127.0.0.1:{taken_port}"
        assert httpx.get(f"http://127.0.0.1:{stack.http_ports['sim']}/healthz", timeout=5).json()["bus_connected"]


def test_a_process_stack_on_a_router_port_the_user_chose_and_found_taken_names_the_router(tmp_path, taken_port):
    stack = Stack("port5", router_endpoint=f"tcp/127.0.0.1:{taken_port}", log_dir=tmp_path)
    with stack:
        with pytest.raises(StackError, match=f"router exited with code {EXIT_PORT_IN_USE}"):
            stack.ensure(("sim",), timeout_s=60)
        assert "sim" not in stack.processes  # checked before stop(), which forgets every process
    assert stack.router_endpoint == f"tcp/127.0.0.1:{taken_port}"
    assert "Address already in use" in (tmp_path / "router.log").read_text()


def test_a_process_stack_on_free_ports_moves_its_router_off_a_port_that_was_taken(tmp_path, taken_port):
    stack = Stack.on_free_ports("port6", log_dir=tmp_path)
    stack.router_endpoint = f"tcp/127.0.0.1:{taken_port}"  # as if another program had bound it in the meantime
    with stack:
        stack.ensure(("sim",), timeout_s=60)
        assert stack.router_endpoint != f"tcp/127.0.0.1:{taken_port}"
        health = httpx.get(f"http://127.0.0.1:{stack.http_ports['sim']}/healthz", timeout=5).json()
        assert health["bus_connected"], health
