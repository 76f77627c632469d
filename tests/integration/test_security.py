"""Who may act: a message or query for one robot must not act on another (issue: episode requests skipped the
robot-id check, so a request naming another robot aborted this robot's episode)."""

from __future__ import annotations

import time

import pytest

from lab.episode_client import start_episode
from lab.scripted_llm import Script, ScriptedLLMServer
from lab.stack import Stack
from shared.bus import open_session
from shared.keys import EPISODE_CONTROL, LLM_USAGE, Stream, key_expr
from shared.messages import ClusterInfo, Clusters, EpisodeRequest, LlmUsageQuery, Scores, decode, encode

from .probes import metric, state

pytestmark = pytest.mark.integration


def _ask(session, key: str, payload: bytes) -> tuple[bool, str]:
    for reply in session.get(key, payload=payload, timeout=10):
        if reply.ok is not None:
            return True, ""
        return False, reply.err.payload.to_bytes().decode()
    raise AssertionError(f"no reply on {key}")


def test_a_query_whose_robot_id_is_not_its_keys_is_refused_and_changes_nothing(stack, session):
    robot = stack.robot_id
    started = start_episode(session, robot, world="procedural", seed=5, max_steps=500)
    before = metric(stack, "sim", "lfg_messages_rejected_total", stream="query", reason="robot_mismatch")
    forged = EpisodeRequest(robot_id="intruder", seq=1, stamp_s=time.time(), world="procedural", seed=6)
    ok, error = _ask(session, key_expr(robot, EPISODE_CONTROL), encode(forged))
    assert not ok and error.startswith("robot_mismatch"), error
    time.sleep(0.5)  # /state is refreshed every 0.2 s
    assert state(stack, "sim")["episode"]["episode_id"] == started.episode_id  # still running, not aborted
    assert metric(stack, "sim", "lfg_messages_rejected_total", stream="query", reason="robot_mismatch") == before + 1

    usage = LlmUsageQuery(robot_id="intruder", seq=1, stamp_s=time.time(), episode_id=started.episode_id)
    ok, error = _ask(session, key_expr(robot, LLM_USAGE), encode(usage))
    assert not ok and error.startswith("robot_mismatch"), error


def _clusters(robot: str, episode: str, frame: int, label: str) -> Clusters:
    return Clusters(robot_id=robot, seq=frame, stamp_s=time.time(), episode_id=episode, frame_id=frame,
                    goal_category="toilet", threshold_m=3.0, clusters=[
                        ClusterInfo(id=0, key=label, labels=[label], center_x_m=1.0, center_y_m=1.0, instance_count=1)])


@pytest.fixture(scope="module")
def llm_alone(tmp_path_factory):
    """The llm service alone, with a chat model (a real HTTP server in this process) that answers at once."""
    with ScriptedLLMServer(Script(reply="Answer: 1")) as server, Stack.on_free_ports(
            "sec", log_dir=tmp_path_factory.mktemp("security-logs"), env={
                "LFG_LLM_VARIANT": "lfg", "LFG_LLM_BACKEND": "openai", "LFG_LLM_BASE_URL": server.base_url,
                "LFG_LLM_MODEL": "scripted", "LFG_LLM_N_SAMPLES": "1", "LFG_LLM_CACHE_PATH": "",
                "LFG_LLM_ROBOTS": "sec,fleet-2", "LFG_LLM_MAX_SETS_PER_MIN": "12",
                "LFG_LLM_FORGET_ROBOT_AFTER_S": "8"}) as stack:
        stack.ensure(("llm",), timeout_s=60)
        yield stack, server


class _Scores:
    def __init__(self, session, robot: str) -> None:
        self.got: list[Scores] = []
        self._sub = session.declare_subscriber(key_expr(robot, Stream.SCORES),
                                               lambda s: self.got.append(decode(s.payload.to_bytes(), Scores)))

    def wait(self, count: int, timeout_s: float) -> list[Scores]:
        deadline = time.monotonic() + timeout_s
        while len(self.got) < count and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.got

    def close(self) -> None:
        self._sub.undeclare()


def test_the_llm_service_spends_nothing_on_a_robot_it_is_not_allowed(llm_alone):
    stack, server = llm_alone
    session = open_session([stack.router_endpoint], timeout_s=10)
    strangers = [f"stranger-{i}" for i in range(50)]
    requests_before = server.request_count
    try:
        for robot in strangers:
            session.put(key_expr(robot, Stream.CLUSTERS), encode(_clusters(robot, "x-1", 1, "sink")))
        allowed = _Scores(session, "fleet-2")
        session.put(key_expr("fleet-2", Stream.CLUSTERS), encode(_clusters("fleet-2", "f-1", 1, "sink")))
        assert allowed.wait(1, timeout_s=20), "the allowed robot got no scores"
        allowed.close()
    finally:
        session.close()
    refused = metric(stack, "llm", "lfg_llm_refused_total", reason="robot_not_allowed")
    robots = state(stack, "llm")["robots"]
    print(f"\nllm: {len(strangers)} robots off the allow-list, {refused:.0f} cluster messages refused, "
          f"{server.request_count - requests_before} model requests (all for the allowed robot)")
    assert refused >= len(strangers)
    assert not set(strangers) & set(robots)
    assert server.request_count - requests_before == 2  # one set, pos and neg prompt, one sample each


def test_the_llm_service_limits_a_robots_rate_and_forgets_it_when_silent(llm_alone):
    stack, server = llm_alone
    session = open_session([stack.router_endpoint], timeout_s=10)
    limited_before = metric(stack, "llm", "lfg_llm_cluster_sets_total", outcome="rate_limited")
    scores = _Scores(session, "sec")
    try:
        started = time.monotonic()
        for frame in range(1, 13):  # the burst: 12 sets, each sent once the one before is answered
            session.put(key_expr("sec", Stream.CLUSTERS), encode(_clusters("sec", "burst-1", frame, f"label{frame}")))
            assert len(scores.wait(frame, timeout_s=5)) == frame, f"set {frame} of the burst was not answered"
        burst_s = time.monotonic() - started
        session.put(key_expr("sec", Stream.CLUSTERS), encode(_clusters("sec", "burst-1", 13, "label13")))
        asked_s = time.monotonic()
        held = len(scores.wait(13, timeout_s=0.5)) == 12
        late = scores.wait(13, timeout_s=10)
        late_s = time.monotonic() - asked_s
        scores.close()
        limited = metric(stack, "llm", "lfg_llm_cluster_sets_total", outcome="rate_limited") - limited_before
        time.sleep(8.5)  # silent for longer than LFG_LLM_FORGET_ROBOT_AFTER_S (and /state's refresh)
        robots = state(stack, "llm")["robots"]
        series_left = metric(stack, "llm", "lfg_llm_cluster_sets_total", robot="sec")
    finally:
        session.close()
    print(f"\nllm rate limit 12 sets/min: a burst of 12 sets answered in {burst_s:.1f} s, the 13th held back and "
          f"answered {late_s:.1f} s later; the robot forgotten after 8 s of silence")
    assert held and limited == 1
    assert len(late) == 13 and late[-1].frame_id == 13 and late_s < 5.5  # a token comes every 5 s
    assert "sec" not in robots and series_left == 0  # forgotten with its series on /metrics
    assert metric(stack, "llm", "lfg_llm_robots_forgotten_total") >= 1
