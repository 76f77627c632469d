"""Steps decided on a timeout are counted per episode, so a lockstep result that depended on the machine's
speed says so (EpisodeStatus.timed_out_steps and timed_out_by, and the eval rows)."""

from __future__ import annotations

import pytest

from lab.episode_client import run_episode
from lab.inproc import InprocStack
from shared.bus import open_session

pytestmark = pytest.mark.integration

LOCKSTEP = {"LFG_LOG_LEVEL": "WARNING", "LFG_SIM_ACTION_TIMEOUT_S": "10"}


def _episode(robot: str, services: tuple[str, ...], env: dict[str, str]) -> tuple[int, dict]:
    with InprocStack(robot, {**LOCKSTEP, **env}) as stack:
        stack.ensure(services, timeout_s=60)
        session = open_session([stack.router_endpoint], timeout_s=10)
        try:
            _, result, status = run_episode(session, robot, timeout_s=120, world="procedural", seed=2,
                                            max_steps=12)
        finally:
            session.close()
    return result.steps, status


def test_frames_mapped_without_their_detections_count_as_timed_out_steps():
    # no perception: every frame's detections are given up on after the mapping's wait
    steps, status = _episode("to-nodet", ("sim", "mapping", "planner"),
                             {"LFG_PLANNER_POLICY": "fbe", "LFG_MAPPING_DETECTIONS_WAIT_S": "0.1"})
    assert steps > 0 and status["timed_out_steps"] == status["planner_steps"]
    assert status["timed_out_by"] == {"detections": status["planner_steps"]}


def test_a_scores_wait_that_runs_out_counts_and_a_healthy_lockstep_counts_nothing():
    # lfg waiting for scores with no llm service: every step that sees clusters waits in vain
    _, starved = _episode("to-noscores", ("sim", "perception", "mapping", "planner"),
                          {"LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_SCORES_WAIT_S": "0.2"})
    assert 0 < starved["timed_out_steps"] <= starved["planner_steps"]
    assert starved["timed_out_by"] == {"scores": starved["timed_out_steps"]}
    _, healthy = _episode("to-fbe", ("sim", "perception", "mapping", "planner"), {"LFG_PLANNER_POLICY": "fbe"})
    assert healthy["planner_steps"] > 0 and healthy["timed_out_steps"] == 0 and healthy["timed_out_by"] == {}
