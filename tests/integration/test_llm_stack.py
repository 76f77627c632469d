"""The LLM service in the loop over a real router: scores reach the planner, and faults degrade to FBE.

The model is either the embedded llama.cpp server (a real HTTP server in the llm service) or
`ScriptedLLMServer`, a real OpenAI-compatible HTTP server in this test process that the tests
script to be slow, to fail with 429 or 500, or to talk nonsense.
"""

from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path

import httpx
import pytest

from lab.episode_client import run_episode
from lab.scripted_llm import Script, ScriptedLLMServer
from lab.stack import ALL_SERVICES, Stack
from shared.bus import open_session
from shared.keys import Stream, key_expr
from shared.messages import ClusterInfo, Clusters, GoalSighting, Scores, decode, encode
from tests.integration.probes import metric, state

pytestmark = pytest.mark.integration

SEED = 4
MAX_STEPS = 60


class ScoresRecorder:
    def __init__(self, session, robot: str) -> None:
        self.scores: list[Scores] = []
        self._sub = session.declare_subscriber(key_expr(robot, Stream.SCORES),
                                               lambda s: self.scores.append(decode(s.payload.to_bytes(), Scores)))

    def close(self) -> None:
        self._sub.undeclare()


def _episode_recording_scores(session, robot: str):
    """Run the standard test episode; returns its result, its status and the scores published meanwhile."""
    recorder = ScoresRecorder(session, robot)
    try:
        _, result, status = run_episode(session, robot, timeout_s=300, world="procedural", seed=SEED,
                                        max_steps=MAX_STEPS)
        time.sleep(0.3)  # scores may trail the result
    finally:
        recorder.close()
    return result, status, recorder.scores


@pytest.fixture(scope="module")
def scripted() -> ScriptedLLMServer:
    with ScriptedLLMServer() as server:
        yield server


@pytest.fixture(scope="module")
def llm_stack(scripted, tmp_path_factory) -> Stack:
    """LFG with the OpenAI-compatible backend pointed at the scripted server; lockstep with a scores wait."""
    stack = Stack.on_free_ports("itllm", log_dir=Path(tmp_path_factory.mktemp("llm-stack-logs")), env={
        "LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_SCORES_WAIT_S": "3", "LFG_LLM_VARIANT": "lfg",
        "LFG_LLM_BACKEND": "openai", "LFG_LLM_BASE_URL": scripted.base_url, "LFG_LLM_MODEL": "scripted",
        "LFG_LLM_N_SAMPLES": "3", "LFG_LLM_TIMEOUT_S": "0.5", "LFG_LLM_MAX_RETRIES": "1",
        "LFG_LLM_BACKOFF_S": "0.05", "LFG_LLM_MAX_RETRY_AFTER_S": "0.2", "LFG_LLM_CACHE_PATH": "",
        "LFG_SIM_ACTION_TIMEOUT_S": "8", "LFG_LLM_ROBOTS": "itllm,other-robot,queue-robot,goal-robot,sighted-robot"})
    with stack:
        stack.ensure(ALL_SERVICES, timeout_s=90)
        yield stack


@pytest.fixture()
def llm_session(llm_stack):
    session = open_session([llm_stack.router_endpoint], timeout_s=10)
    yield session
    session.close()


def test_scores_from_the_model_reach_the_planner_keyed_by_cluster_content(llm_stack, llm_session, scripted):
    scripted.script = Script(reply="Reasoning: the first group looks right.\nAnswer: 1")
    clusters_seen: set[str] = set()
    sub = llm_session.declare_subscriber(
        key_expr(llm_stack.robot_id, Stream.CLUSTERS),
        lambda s: clusters_seen.update(c.key for c in decode(s.payload.to_bytes(), Clusters).clusters))
    try:
        result, status, published = _episode_recording_scores(llm_session, llm_stack.robot_id)
    finally:
        sub.undeclare()
    assert result.steps > 0
    scored = [s for s in published if s.scores]
    assert scored, "no scores were published"
    for message in scored:
        assert message.variant == "lfg" and message.goal_category == result.goal_category
        assert {s.key for s in message.scores} <= clusters_seen
        # "Answer: 1" to both prompts: cluster 1 of each set gets pos = neg = 1, the others 0
        assert sorted(round(s.pos, 3) for s in message.scores)[-1] == 1.0
        # the 3 samples of each question in one request (n): 2 requests a set
        assert message.reasonings and message.llm_requests == 2
    # spent by the llm service on this episode >= behind the scores the planner received; 2 per set
    assert status["llm_requests"] >= status["llm_requests_used"] > 0 and status["llm_tokens"] > 0
    assert status["llm_requests_used"] == 2 * len([s for s in published if s.episode_id == result.episode_id])
    assert state(llm_stack, "planner")["scored_clusters"] > 0


def _nonsense_replies() -> Script:
    replies = itertools.cycle(["Answer: 99", "Answer: all of them", "", "The kitchen, I suppose.",
                               "Reasoning: none fit\nAnswer: 0"])
    lock = threading.Lock()

    def reply(_messages) -> str:
        with lock:
            return next(replies)

    return Script(reply=reply)


FAULTS = {
    "http_500": (lambda: Script(always_status=500), "lfg_llm_failed_requests_total", {"reason": "http_5xx"}),
    "http_429": (lambda: Script(always_status=429, retry_after_s=0.1), "lfg_llm_failed_requests_total",
                 {"reason": "http_429"}),
    "slow": (lambda: Script(delay_s=2.0), "lfg_llm_failed_requests_total", {"reason": "timeout"}),
    "garbage_body": (lambda: Script(raw_body=b"\x00not json at all"), "lfg_llm_failed_requests_total",
                     {"reason": "bad_response"}),
    "nonsense": (_nonsense_replies, "lfg_llm_replies_total", {"status": "out_of_range"}),
}


@pytest.mark.parametrize("fault", list(FAULTS))
def test_llm_fault_leaves_clusters_unscored_and_the_robot_explores_like_fbe(fault, llm_stack, llm_session,
                                                                            scripted, stack, session):
    make_script, counter, labels = FAULTS[fault]
    scripted.script = make_script()
    before = metric(llm_stack, "llm", counter, **labels)
    result, _, published = _episode_recording_scores(llm_session, llm_stack.robot_id)
    assert result.end_reason in ("stop", "max_steps")
    assert metric(llm_stack, "llm", counter, **labels) > before
    assert all(not s.scores for s in published if s.episode_id == result.episode_id)
    assert any(s.unscored for s in published) or fault == "slow"
    assert httpx.get(f"http://127.0.0.1:{llm_stack.http_ports['llm']}/healthz", timeout=5).status_code == 200
    # with every cluster unscored, h(f) is minus the distance: the same episode as FBE on the FBE stack
    _, fbe, _ = run_episode(session, stack.robot_id, timeout_s=300, world="procedural", seed=SEED,
                            max_steps=MAX_STEPS)
    assert (result.steps, result.success, round(result.path_length_m, 6)) == \
        (fbe.steps, fbe.success, round(fbe.path_length_m, 6))


def test_llm_service_answers_the_clusters_of_every_robot_it_is_allowed(llm_stack, llm_session, scripted):
    scripted.script = Script(reply="Reasoning: scripted.\nAnswer: 2")
    got: list[Scores] = []
    sub = llm_session.declare_subscriber(key_expr("other-robot", Stream.SCORES),
                                         lambda s: got.append(decode(s.payload.to_bytes(), Scores)))
    clusters = Clusters(robot_id="other-robot", seq=1, stamp_s=time.time(), episode_id="foreign-1", frame_id=3,
                        goal_category="toilet", threshold_m=6.0, clusters=[
                            ClusterInfo(id=0, key="bed, dresser", labels=["bed", "dresser"], center_x_m=1.0,
                                        center_y_m=1.0, instance_count=2),
                            ClusterInfo(id=1, key="bathtub, sink", labels=["bathtub", "sink"], center_x_m=5.0,
                                        center_y_m=1.0, instance_count=2)])
    try:
        llm_session.put(key_expr("other-robot", Stream.CLUSTERS), encode(clusters))
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert got, "no scores for the other robot"
    answer = got[0]
    assert answer.robot_id == "other-robot" and answer.set_key == clusters.set_key()
    # clusters are numbered in a stable order by their text: 1 = "bathtub, sink", 2 = "bed, dresser"
    assert {s.key: s.pos for s in answer.scores} == {"bathtub, sink": 0.0, "bed, dresser": 1.0}


@pytest.mark.timeout(900)
def test_lfg_episode_with_the_embedded_llama_cpp_model_runs_to_the_end(tmp_path):
    stack = Stack.on_free_ports("itemb", log_dir=tmp_path, env={
        "LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_SCORES_WAIT_S": "60", "LFG_LLM_VARIANT": "lfg",
        "LFG_LLM_N_SAMPLES": "1", "LFG_LLM_MAX_TOKENS": "32", "LFG_LLM_MAX_CLUSTERS": "4",
        "LFG_LLM_CACHE_PATH": str(tmp_path / "cache.sqlite"), "LFG_SIM_ACTION_TIMEOUT_S": "30"})
    with stack:
        stack.ensure(ALL_SERVICES, timeout_s=120)
        session = open_session([stack.router_endpoint], timeout_s=10)
        try:
            # a short episode: each new cluster set (at most 4 clusters shown) waits for the model, about 2 s
            # a request on 2 cores
            _, result, status = run_episode(session, stack.robot_id, timeout_s=600, world="procedural", seed=SEED,
                                            max_steps=12)
            llm = state(stack, "llm")
        finally:
            session.close()
    assert result.end_reason in ("stop", "max_steps") and result.steps > 0
    assert llm["totals"]["published"] > 0 and llm["client"]["completion_tokens"] > 0
    assert status["llm_requests"] > 0 and status["llm_tokens"] > 0
    assert (tmp_path / "cache.sqlite").is_file()


def _cluster_set(robot: str, episode: str, frame: int, *label_sets: tuple[str, ...]) -> Clusters:
    return Clusters(robot_id=robot, seq=frame, stamp_s=time.time(), episode_id=episode, frame_id=frame,
                    goal_category="bed", threshold_m=6.0, clusters=[
                        ClusterInfo(id=i, key=", ".join(sorted(labels)), labels=sorted(labels), center_x_m=float(i),
                                    center_y_m=0.0, instance_count=1) for i, labels in enumerate(label_sets)])


def test_stale_cluster_sets_are_cancelled_or_superseded_and_never_answered(llm_stack, llm_session, scripted):
    robot = "queue-robot"
    scripted.script = Script(delay_s=0.4, reply="Answer: 1")
    got: list[Scores] = []
    sub = llm_session.declare_subscriber(key_expr(robot, Stream.SCORES),
                                         lambda s: got.append(decode(s.payload.to_bytes(), Scores)))
    key = key_expr(robot, Stream.CLUSTERS)
    first = _cluster_set(robot, "q-1", 1, ("sink",))
    disjoint = _cluster_set(robot, "q-1", 2, ("oven",))              # shares nothing: `first` is dropped
    overlapping = _cluster_set(robot, "q-1", 3, ("oven",), ("tv",))  # waits for `disjoint`
    newest = _cluster_set(robot, "q-1", 4, ("oven",), ("tv", "couch"))  # replaces `overlapping` in the queue
    cancelled_before = metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="cancelled_disjoint")
    superseded_before = metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="superseded")
    try:
        for message in (first, disjoint, overlapping, newest):
            llm_session.put(key, encode(message))
            time.sleep(0.05)
        deadline = time.monotonic() + 30
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # room for an answer that should not come
    finally:
        sub.undeclare()
    assert [s.set_key for s in got] == [disjoint.set_key(), newest.set_key()]
    assert metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="cancelled_disjoint") == cancelled_before + 1
    assert metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="superseded") == superseded_before + 1


def test_once_the_goal_is_in_the_map_no_more_sets_are_polled(llm_stack, llm_session, scripted):
    """Issue 50: with the goal sighted the planner heads for it, so no score can change its path."""
    robot = "goal-robot"
    scripted.script = Script(reply="Answer: 1")
    got: list[Scores] = []
    sub = llm_session.declare_subscriber(key_expr(robot, Stream.SCORES),
                                         lambda s: got.append(decode(s.payload.to_bytes(), Scores)))
    sighting = GoalSighting(robot_id=robot, seq=1, stamp_s=time.time(), episode_id="g-1", frame_id=5,
                            category="toilet", points_xy=[[1.0, 2.0]])
    skipped_before = metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="goal_in_map")
    try:
        llm_session.put(key_expr(robot, Stream.GOAL_SIGHTING), encode(sighting))
        time.sleep(0.5)
        llm_session.put(key_expr(robot, Stream.CLUSTERS), encode(_cluster_set(robot, "g-1", 6, ("sink",))))
        time.sleep(1.5)
        skipped = metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", outcome="goal_in_map") - skipped_before
        # answered at once and at no cost, every cluster unscored (a planner that waits for it goes on)
        assert skipped == 1 and [(s.episode_id, s.scores, s.unscored, s.llm_requests) for s in got] == \
            [("g-1", [], ["sink"], 0)]
        got.clear()
        llm_session.put(key_expr(robot, Stream.CLUSTERS), encode(_cluster_set(robot, "g-2", 1, ("sink",))))
        deadline = time.monotonic() + 20
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
    assert [s.episode_id for s in got] == ["g-2"]  # the next episode is polled again


def test_a_set_being_asked_when_the_goal_is_sighted_is_answered_once_and_counted_once(llm_stack, llm_session,
                                                                                      scripted):
    robot = "sighted-robot"
    scripted.script = Script(delay_s=0.4, reply="Answer: 1")  # the set is still being asked at the sighting
    got: list[Scores] = []
    sub = llm_session.declare_subscriber(key_expr(robot, Stream.SCORES),
                                         lambda s: got.append(decode(s.payload.to_bytes(), Scores)))

    def outcomes() -> dict[str, float]:
        return {o: metric(llm_stack, "llm", "lfg_llm_cluster_sets_total", robot=robot, outcome=o)
                for o in ("goal_in_map", "cancelled_goal_in_map", "scored")}

    try:
        llm_session.put(key_expr(robot, Stream.CLUSTERS), encode(_cluster_set(robot, "s-1", 2, ("sink",))))
        time.sleep(0.15)
        llm_session.put(key_expr(robot, Stream.GOAL_SIGHTING), encode(GoalSighting(
            robot_id=robot, seq=1, stamp_s=time.time(), episode_id="s-1", frame_id=3, category="bed",
            points_xy=[[1.0, 2.0]])))
        time.sleep(1.5)  # past the scripted reply: a set not really cancelled would be answered a second time
    finally:
        sub.undeclare()
    counted = outcomes()
    assert [(s.scores, s.unscored, s.llm_requests) for s in got] == [([], ["sink"], 0)], counted
    assert counted == {"goal_in_map": 0.0, "cancelled_goal_in_map": 1.0, "scored": 0.0}
