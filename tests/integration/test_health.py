"""/healthz tells a service whose bus is gone from one that works: 503 while no router is reachable."""

from __future__ import annotations

import time

import httpx
import pytest

from lab.stack import Stack

pytestmark = pytest.mark.integration


def wait_for_status(url: str, status: int, timeout_s: float) -> float:
    """Seconds until `url` answered `status`; fails after timeout_s."""
    started = time.monotonic()
    while time.monotonic() - started < timeout_s:
        if httpx.get(url, timeout=5).status_code == status:
            return time.monotonic() - started
        time.sleep(0.1)
    raise AssertionError(f"{url} did not answer {status} within {timeout_s} s")


def test_healthz_answers_503_while_the_router_is_down_and_200_once_it_is_back(tmp_path):
    with Stack.on_free_ports("health1", log_dir=tmp_path) as stack:
        stack.ensure(("sim",), timeout_s=60)
        url = f"http://127.0.0.1:{stack.http_ports['sim']}/healthz"
        assert httpx.get(url, timeout=5).json()["status"] == "ok"
        router = stack.processes.pop("router")
        router.kill()
        router.wait(timeout=10)
        down_s = wait_for_status(url, 503, timeout_s=30)
        assert httpx.get(url, timeout=5).json() | {"uptime_s": 0} == {
            "status": "bus_down", "service": "sim", "robot_id": "health1", "bus_connected": False, "uptime_s": 0,
            "silent_inputs_s": {}}
        stack.start_router()
        back_s = wait_for_status(url, 200, timeout_s=30)
        print(f"\nhealthz: 503 {down_s:.1f} s after the router was killed, 200 {back_s:.1f} s after its restart")


def test_healthz_answers_503_while_an_input_the_episode_needs_is_silent_and_state_shows_who_is_alive(tmp_path):
    from lab.episode_client import start_episode
    from lab.stack import ROBOT_SERVICES
    from shared.bus import open_session

    from .probes import state

    env = {"LFG_PLANNER_INPUT_SILENCE_S": "2", "LFG_SIM_ACTION_TIMEOUT_S": "2", "LFG_SIM_MAX_RESENDS": "60"}
    with Stack.on_free_ports("health2", log_dir=tmp_path, env=env) as stack:
        stack.ensure(ROBOT_SERVICES, timeout_s=90)
        planner = f"http://127.0.0.1:{stack.http_ports['planner']}/healthz"
        sim = f"http://127.0.0.1:{stack.http_ports['sim']}/healthz"
        assert httpx.get(planner, timeout=5).status_code == 200  # no episode: nothing is expected
        time.sleep(0.5)
        assert state(stack, "planner")["services_alive"] == sorted(ROBOT_SERVICES)
        session = open_session([stack.router_endpoint], timeout_s=10)
        start_episode(session, stack.robot_id, world="procedural", seed=3, max_steps=300)
        time.sleep(1.0)
        mapping = stack.processes.pop("mapping")
        mapping.kill()
        mapping.wait(timeout=10)
        planner_s = wait_for_status(planner, 503, timeout_s=30)
        sim_s = wait_for_status(sim, 503, timeout_s=30)
        assert httpx.get(planner, timeout=5).json()["status"] == "input_silent"
        assert set(httpx.get(planner, timeout=5).json()["silent_inputs_s"]) == {"map/grid"}
        assert set(httpx.get(sim, timeout=5).json()["silent_inputs_s"]) == {"cmd/action"}
        time.sleep(0.5)
        alive = state(stack, "planner")["services_alive"]
        assert "mapping" not in alive and "sim" in alive
        stack.start_service("mapping")
        back_s = wait_for_status(planner, 200, timeout_s=60)
        wait_for_status(sim, 200, timeout_s=30)
        session.close()
    print(f"\nmapping killed mid-episode: planner 503 input_silent after {planner_s:.1f} s, sim after {sim_s:.1f} s; "
          f"planner 200 again {back_s:.1f} s after mapping was started again")
