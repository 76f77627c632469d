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
            "status": "bus_down", "service": "sim", "robot_id": "health1", "bus_connected": False, "uptime_s": 0}
        stack.start_router()
        back_s = wait_for_status(url, 200, timeout_s=30)
        print(f"\nhealthz: 503 {down_s:.1f} s after the router was killed, 200 {back_s:.1f} s after its restart")
