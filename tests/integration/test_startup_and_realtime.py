"""Services that start before the router wait for it; realtime mode runs an episode at a fixed rate."""

from __future__ import annotations

import time

import pytest

from shared.bus import open_session
from shared.episode_client import run_episode
from shared.stack import ROBOT_SERVICES, Stack

pytestmark = pytest.mark.integration


def test_services_started_before_the_router_join_it_and_run_a_realtime_episode(tmp_path):
    stack = Stack.on_free_ports("rt1", env={"LFG_SIM_MODE": "realtime", "LFG_SIM_REALTIME_RATE_HZ": "20"},
                                log_dir=tmp_path)
    with stack:
        for service in ROBOT_SERVICES:
            stack.start_service(service)
        time.sleep(2.0)  # the services are now retrying against a router that is not there
        assert all(proc.poll() is None for proc in stack.processes.values())
        stack.start_router()
        session = open_session([stack.router_endpoint], timeout_s=30)
        try:
            stack.wait_alive(session, ROBOT_SERVICES, timeout_s=60)
            started = time.monotonic()
            _, result, _ = run_episode(session, stack.robot_id, timeout_s=120, world="procedural", seed=4,
                                       max_steps=80)
            elapsed = time.monotonic() - started
        finally:
            session.close()
    assert result.end_reason in ("stop", "max_steps") and result.steps > 0
    # at 20 Hz, every step costs at least one tick: the sim did not run faster than its rate
    assert elapsed >= result.steps / 20.0 * 0.9
