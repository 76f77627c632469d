"""Services that start before the router wait for it; realtime mode runs an episode at a fixed rate; the
sim's episode settings come from its environment."""

from __future__ import annotations

import time

import pytest

from lab.episode_client import run_episode, start_episode
from lab.stack import ROBOT_SERVICES, Stack
from shared.bus import open_session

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


def test_the_sim_generates_starts_from_its_configured_minimum_distance(tmp_path):
    # with the default 5 m minimum, seeds 2 and 3 start 6.3 m and 5.2 m from their goals
    stack = Stack.on_free_ports("geo1", env={"LFG_SIM_EPISODE_MIN_GEODESIC_M": "10"}, log_dir=tmp_path)
    with stack:
        stack.ensure(["sim"], timeout_s=60)
        session = open_session([stack.router_endpoint], timeout_s=30)
        try:
            starts = [start_episode(session, stack.robot_id, world="procedural", seed=seed).geodesic_start_m
                      for seed in range(4)]
        finally:
            session.close()
    assert all(10.0 <= d <= 30.0 for d in starts), starts
