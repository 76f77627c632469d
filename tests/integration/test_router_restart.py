"""The router killed and started again mid-episode: the episode finishes and no message of a recovered stream
is lost (issue: in realtime the frames sent during the outage were lost). Every service counts what it
received and the sequence numbers it is missing on each stream; the sim counts the frames it sent."""

from __future__ import annotations

import threading
import time

import httpx
import pytest

from lab.episode_client import run_episode
from lab.stack import ROBOT_SERVICES, Stack, router_reachable
from shared.bus import open_session

from .probes import metric, state

pytestmark = pytest.mark.integration


@pytest.mark.timeout(300)
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_an_episode_survives_a_router_restart_and_no_frame_is_lost(tmp_path, mode):
    env = {"LFG_SIM_MODE": mode, "LFG_SIM_ACTION_TIMEOUT_S": "2", "LFG_SIM_MAX_RESENDS": "30"}
    with Stack.on_free_ports(f"rr-{mode}", log_dir=tmp_path, env=env) as stack:
        stack.ensure(ROBOT_SERVICES, timeout_s=90)
        outcome: dict = {}

        def episode() -> None:
            session = open_session([stack.router_endpoint], timeout_s=30)
            outcome["result"] = run_episode(session, stack.robot_id, timeout_s=240, world="procedural", seed=3,
                                            max_steps=200)[1]
            session.close()

        runner = threading.Thread(target=episode)
        runner.start()
        deadline = time.monotonic() + 60
        while state(stack, "sim")["episode"].get("step", 0) < 10 and time.monotonic() < deadline:
            time.sleep(0.1)
        router = stack.processes.pop("router")
        router.kill()
        router.wait(timeout=10)
        down_at = time.monotonic()
        time.sleep(2.0)
        stack.start_router()
        while not router_reachable(stack.router_endpoint):
            time.sleep(0.05)
        reconnect_s = {}  # seconds from the router's restart until each service's /healthz says connected
        while len(reconnect_s) < len(ROBOT_SERVICES) and time.monotonic() - down_at < 60:
            for service in set(ROBOT_SERVICES) - set(reconnect_s):
                if httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/healthz", timeout=5).status_code == 200:
                    reconnect_s[service] = round(time.monotonic() - down_at - 2.0, 2)
            time.sleep(0.05)
        runner.join(timeout=240)
        time.sleep(1.0)  # the last recoveries
        sent = state(stack, "sim")["frames_sent"]
        got = {s: metric(stack, s, "lfg_messages_received_total", stream="sensors/frame")
               for s in ("perception", "mapping")}
        missing = {s: metric(stack, s, "lfg_messages_missing") + metric(stack, s, "lfg_messages_lost_total")
                   for s in ROBOT_SERVICES}
    result = outcome["result"]
    print(f"\n{mode}: router down 2.0 s; services connected again {reconnect_s} s after its restart; episode "
          f"{result.end_reason} after {result.steps} steps; frames sent {sent}, received {got}; "
          f"sequence numbers missing or lost, over every stream each service reads: {missing}")
    assert result.end_reason in ("stop", "max_steps")
    assert got == {"perception": sent, "mapping": sent}
    assert missing == dict.fromkeys(ROBOT_SERVICES, 0.0)
