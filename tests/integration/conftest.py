"""Fixtures that start a real Zenoh router and every service as its own process, on free ports."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.bus import open_session
from shared.stack import ROBOT_SERVICES, Stack, free_port


@pytest.fixture(scope="session")
def stack(tmp_path_factory) -> Stack:
    log_dir = tmp_path_factory.mktemp("stack-logs")
    stack = Stack(robot_id="it1", router_endpoint=f"tcp/127.0.0.1:{free_port()}",
                  http_ports={name: free_port() for name in ROBOT_SERVICES},
                  env={"LFG_LOG_LEVEL": "INFO", "LFG_SIM_ACTION_TIMEOUT_S": "3"}, log_dir=Path(log_dir))
    try:
        stack.ensure(timeout_s=90)
        yield stack
    finally:
        stack.stop()


@pytest.fixture()
def session(stack):
    session = open_session([stack.router_endpoint], timeout_s=10)
    yield session
    session.close()
