"""A service killed and started again mid-episode: the episode still ends in success (issue: a restarted
mapping never learned the goal, as the task is published once; the task stream is now latched). A planner
restarted just after mapping had published a step never got that step again, and lockstep stalled until the
sim gave up; mapping now answers a frame the sim sends again with the messages it made for it. A sim started
again takes its episode up from LFG_SIM_STATE_PATH."""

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
           "LFG_SIM_STATE_PATH": str(tmp_path / "sim-episode.json")}  # a sim started again goes on with its episode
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
        process = stack.processes.pop(victim)
        process.kill()
        process.wait(timeout=10)
        restarted = time.monotonic()
        stack.start_service(victim)
        stack.wait_alive(session, (victim,), timeout_s=60)
        back_s = time.monotonic() - restarted
        if victim == "mapping":  # its map reopens with the next frame the sim sends again
            deadline = time.monotonic() + 30
            while state(stack, "mapping")["episode_id"] is None and time.monotonic() < deadline:
                time.sleep(0.2)
            assert state(stack, "mapping")["goal"] is not None, "the restarted mapping does not know the goal"
        runner.join(timeout=240)
        session.close()
    result = outcome["result"]
    print(f"\n{victim} killed at step {killed_at}, alive again {back_s:.1f} s later; episode: {result.end_reason}, "
          f"success {result.success}, {result.steps} steps")
    assert result.success, result


def test_a_sim_whose_saved_episode_is_unreadable_starts_without_it(tmp_path):
    saved = tmp_path / "sim-episode.json"
    saved.write_text('{"request": {"world": "moon"}, "episode_id": ')
    with Stack.on_free_ports("restart-bad", log_dir=tmp_path, env={"LFG_SIM_STATE_PATH": str(saved)}) as stack:
        stack.ensure(("sim",), timeout_s=60)
        assert state(stack, "sim")["episode"] == {"running": False}
    assert not saved.exists()
    assert "saved episode not resumed" in (tmp_path / "sim.log").read_text()
