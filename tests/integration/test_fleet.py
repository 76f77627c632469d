"""A fleet on one llm service: three robots, each with its own sim, perception, mapping and planner, run
their episodes at once on one router, and one llm service scores them all (issue 50). Every robot is scored,
its scores reach only its own planner, and every episode finishes."""

from __future__ import annotations

import threading

import pytest

from lab.episode_client import run_episode
from lab.stack import ROBOT_SERVICES, Stack, free_endpoint, free_port

from .probes import metric, state

pytestmark = pytest.mark.integration

ROBOTS = ("fleet-a", "fleet-b", "fleet-c")
ENV = {"LFG_PLANNER_POLICY": "lfg", "LFG_LLM_VARIANT": "embedding", "LFG_LLM_CACHE_PATH": "",
       "LFG_LLM_ROBOTS": ",".join(ROBOTS), "LFG_SIM_ACTION_TIMEOUT_S": "10"}


@pytest.mark.timeout(400)
def test_three_robots_share_one_llm_service_and_every_one_is_scored_and_finishes(tmp_path):
    endpoint = free_endpoint()
    stacks = [Stack(robot_id=robot, router_endpoint=endpoint, env=ENV, log_dir=tmp_path / robot, own_ports=False,
                    http_ports={"sim": free_port(), "perception": free_port(), "mapping": free_port(),
                                "planner": free_port(), "llm": free_port()}) for robot in ROBOTS]
    outcomes: dict[str, object] = {}
    try:
        stacks[0].ensure((*ROBOT_SERVICES, "llm"), timeout_s=120)  # the router and the one llm service
        for stack in stacks[1:]:
            stack.ensure(ROBOT_SERVICES, timeout_s=120)
        from shared.bus import open_session

        session = open_session([endpoint], timeout_s=10)

        def run(robot: str, seed: int) -> None:
            outcomes[robot] = run_episode(session, robot, timeout_s=300, world="procedural", seed=seed,
                                          max_steps=300)[1]

        runners = [threading.Thread(target=run, args=(robot, 3 + i)) for i, robot in enumerate(ROBOTS)]
        for runner in runners:
            runner.start()
        for runner in runners:
            runner.join(timeout=330)
        llm = stacks[0]
        scored = {robot: metric(llm, "llm", "lfg_llm_cluster_sets_total", robot=robot) for robot in ROBOTS}
        used = {robot: state(stack, "planner")["scored_clusters"] for robot, stack in zip(ROBOTS, stacks)}
        robots_seen = set(state(llm, "llm")["robots"])
        session.close()
    finally:
        for stack in reversed(stacks):
            stack.stop()
    print(f"\nfleet: {({r: (o.end_reason, o.steps) for r, o in outcomes.items()})}; cluster sets answered per robot "
          f"{scored}; clusters scored in each planner {used}")
    assert set(outcomes) == set(ROBOTS) and all(o.end_reason in ("stop", "max_steps") for o in outcomes.values())
    assert robots_seen == set(ROBOTS)
    assert all(scored[robot] > 0 and used[robot] > 0 for robot in ROBOTS)
