"""Fixtures that start a real Zenoh router and every service as its own process, on free ports."""

from __future__ import annotations

from pathlib import Path

import pytest

from lab.stack import ALL_SERVICES, Stack
from shared.bus import open_session


@pytest.fixture(scope="session")
def stack(tmp_path_factory) -> Stack:
    log_dir = tmp_path_factory.mktemp("stack-logs")
    # FBE, with the LLM service beside it (random scores, which an FBE planner ignores) so that every
    # service is exercised by the stack tests
    stack = Stack.on_free_ports("it1", env={"LFG_LOG_LEVEL": "INFO", "LFG_SIM_ACTION_TIMEOUT_S": "3",
                                            "LFG_LLM_VARIANT": "random", "LFG_LLM_CACHE_PATH": "",
                                            # the house files the tests write
                                            "LFG_SIM_HOUSE_DIRS": str(tmp_path_factory.getbasetemp())},
                                log_dir=Path(log_dir))
    try:
        stack.ensure(ALL_SERVICES, timeout_s=90)
        yield stack
    finally:
        stack.stop()


@pytest.fixture()
def session(stack):
    session = open_session([stack.router_endpoint], timeout_s=10)
    yield session
    session.close()
