"""A service killed and started again mid-episode: the episode still ends in success (issue: a restarted
mapping never learned the goal, as the task is published once; the task stream is now latched). A planner
restarted just after mapping had published a step never got that step again, and lockstep stalled until the
sim gave up; mapping now answers a frame the sim sends again with the messages it made for it. A sim started
again takes its episode up from LFG_SIM_STATE_PATH, and a mapping started again its map from
LFG_MAPPING_STATE_PATH (before, it began a new map from the next frame and explored the house again)."""

from __future__ import annotations

import threading
import time

import pytest

from lab.episode_client import run_episode
from lab.stack import ROBOT_SERVICES, Stack
from shared.bus import open_session

from .probes import state

pytestmark = pytest.mark.integration

SEED, MAX_STEPS = 3, 200


def _wait_for_step(stack: Stack, step: int, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        episode = state(stack, "sim")["episode"]
        if episode.get("step", 0) >= step:
            return
        time.sleep(0.1)
    raise AssertionError(f"the episode did not reach step {step}")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("victim", ["mapping", "perception", "planner", "llm", "sim"])
def test_a_service_restarted_mid_episode_rejoins_and_the_episode_succeeds(tmp_path, victim):
    env = {"LFG_SIM_ACTION_TIMEOUT_S": "2", "LFG_SIM_MAX_RESENDS": "30",
           # a sim started again goes on with its episode, a mapping with its map
           "LFG_SIM_STATE_PATH": str(tmp_path / "sim-episode.json"),
           "LFG_MAPPING_STATE_PATH": str(tmp_path / "map.npz")}
    services = ROBOT_SERVICES
    if victim == "llm":  # LFG with the embedding scorer in the llm service; while it is down the planner is FBE
        env |= {"LFG_PLANNER_POLICY": "lfg", "LFG_LLM_VARIANT": "embedding", "LFG_LLM_CACHE_PATH": ""}
        services = (*ROBOT_SERVICES, "llm")
    with Stack.on_free_ports(f"restart-{victim}", log_dir=tmp_path, env=env) as stack:
        stack.ensure(services, timeout_s=90)
        session = open_session([stack.router_endpoint], timeout_s=10)
        outcome: dict = {}
        runner = threading.Thread(target=lambda: outcome.update(zip(("started", "result", "status"), run_episode(
            session, stack.robot_id, timeout_s=240, world="procedural", seed=SEED, max_steps=MAX_STEPS))))
        runner.start()
        _wait_for_step(stack, 10)
        killed_at = state(stack, "sim")["episode"].get("step")
        mapped_before = state(stack, "mapping")
        process = stack.processes.pop(victim)
        process.kill()
        process.wait(timeout=10)
        restarted = time.monotonic()
        stack.start_service(victim)
        stack.wait_alive(session, (victim,), timeout_s=60)
        back_s = time.monotonic() - restarted
        if victim == "mapping":  # it goes on with the map it had, not a new one
            mapped_after = state(stack, "mapping")
            print(f"\nmapping before the kill: {mapped_before['steps']} steps, explored "
                  f"{mapped_before['explored_fraction']}; after the restart: {mapped_after['steps']} steps, explored "
                  f"{mapped_after['explored_fraction']}")
            assert mapped_after["episode_id"] == mapped_before["episode_id"]
            assert mapped_after["goal"] is not None, "the restarted mapping does not know the goal"
            assert mapped_after["steps"] >= mapped_before["steps"] - 1  # the last may have died before its save
            assert mapped_after["explored_fraction"] >= 0.9 * mapped_before["explored_fraction"] > 0
        runner.join(timeout=240)
        session.close()
    result = outcome["result"]
    print(f"\n{victim} killed at step {killed_at}, alive again {back_s:.1f} s later; episode: {result.end_reason}, "
          f"success {result.success}, {result.steps} steps")
    assert result.success, result


@pytest.mark.parametrize("service, variable, file_name, content, message", [
    ("sim", "LFG_SIM_STATE_PATH", "sim-episode.json", b'{"request": {"world": "moon"}, "episode_id": ',
     "saved episode not resumed"),
    ("mapping", "LFG_MAPPING_STATE_PATH", "map.npz", b"PK\x03\x04 half a zip", "saved map not resumed"),
])
def test_a_service_whose_saved_state_is_unreadable_starts_without_it(tmp_path, service, variable, file_name,
                                                                      content, message):
    saved = tmp_path / file_name
    saved.write_bytes(content)
    with Stack.on_free_ports(f"restart-bad-{service}", log_dir=tmp_path, env={variable: str(saved)}) as stack:
        stack.ensure((service,), timeout_s=60)
        idle = state(stack, service)
        assert idle["episode"] == {"running": False} if service == "sim" else idle["episode_id"] is None
    assert not saved.exists()
    assert message in (tmp_path / f"{service}.log").read_text()
