"""Hybrid scoring over a real router: the planner's own embedding scores at once, the LLM's when they come.

The LLM is `ScriptedLLMServer` (a real OpenAI-compatible HTTP server in this process) answering
"Answer: 1" after a delay, so its scores reach the planner well after the embedding scores did.
"""

from __future__ import annotations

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
from shared.messages import Scores, decode
from tests.integration.probes import metric

pytestmark = pytest.mark.integration

LLM_DELAY_S = 1.5
DELIVERY_S = 0.5  # a published score reaches the planner's /scores well within this


@pytest.fixture(scope="module")
def hybrid_stack(tmp_path_factory):
    with ScriptedLLMServer() as scripted:
        scripted.script = Script(delay_s=LLM_DELAY_S, reply="Reasoning: the first group.\nAnswer: 1")
        stack = Stack.on_free_ports("ithybrid", log_dir=Path(tmp_path_factory.mktemp("hybrid-logs")), env={
            "LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_LOCAL_EMBEDDING": "true", "LFG_PLANNER_SCORES_WAIT_S": "0",
            "LFG_LLM_VARIANT": "lfg", "LFG_LLM_BACKEND": "openai", "LFG_LLM_BASE_URL": scripted.base_url,
            "LFG_LLM_MODEL": "scripted", "LFG_LLM_N_SAMPLES": "1", "LFG_LLM_TIMEOUT_S": "10",
            "LFG_LLM_CACHE_PATH": ""})
        with stack:
            stack.ensure(ALL_SERVICES, timeout_s=120)
            yield stack


def test_embedding_scores_come_at_once_and_llm_scores_replace_them(hybrid_stack):
    planner_url = f"http://127.0.0.1:{hybrid_stack.http_ports['planner']}/scores"
    snapshots: list[tuple[float, dict]] = []
    done = threading.Event()

    def watch() -> None:
        with httpx.Client(timeout=5) as client:
            while not done.is_set():
                snapshots.append((time.monotonic(), client.get(planner_url).json()))
                time.sleep(0.05)

    session = open_session([hybrid_stack.router_endpoint], timeout_s=10)
    published: list[tuple[float, Scores]] = []
    sub = session.declare_subscriber(key_expr(hybrid_stack.robot_id, Stream.SCORES),
                                     lambda s: published.append((time.monotonic(),
                                                                 decode(s.payload.to_bytes(), Scores))))
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        _, result, _ = run_episode(session, hybrid_stack.robot_id, timeout_s=300, world="procedural", seed=4,
                                   max_steps=150)
        deadline = time.monotonic() + 20  # let the last LLM answers land while the planner still holds them
        while time.monotonic() < deadline and not any(m.scores for _, m in published):
            time.sleep(0.2)
        time.sleep(0.5)
    finally:
        done.set()
        watcher.join(timeout=5)
        sub.undeclare()
        session.close()

    episode = [(t, snap) for t, snap in snapshots if snap["episode_id"] == result.episode_id]
    first_sources: dict[str, tuple[float, str]] = {}
    for t, snap in episode:
        for row in snap["clusters"]:
            first_sources.setdefault(row["key"], (t, row["source"]))
    assert first_sources, "the planner never held any scores"
    # the robot never waited for the model: every cluster was first scored on the robot
    assert {source for _, source in first_sources.values()} == {"embedding"}

    llm_scores = {s.key: (s.pos, s.neg) for _, m in published if m.episode_id == result.episode_id
                  for s in m.scores}
    assert llm_scores, "no LLM scores arrived during the episode"
    # the model keeps answering queued sets after the episode: a key scored (again) just before the last
    # snapshot may not have reached the planner by then, so only keys settled well before it are compared
    final_s, final_snapshot = episode[-1]
    unsettled = {s.key for t, m in published if t > final_s - DELIVERY_S for s in m.scores}
    final = {row["key"]: row for row in final_snapshot["clusters"] if row["key"] not in unsettled}
    replaced = [key for key in llm_scores if key in final]
    assert replaced
    for key in replaced:
        # LLM_WEIGHT 1: the model's fractions replace the embedding scores exactly
        assert final[key]["source"] == "both"
        assert (final[key]["pos"], final[key]["neg"]) == pytest.approx(llm_scores[key])
    assert metric(hybrid_stack, "planner", "lfg_planner_local_embedding_sets_total") > 0


def test_a_missing_embedding_model_stops_the_planner_before_it_joins_the_bus(tmp_path):
    import subprocess
    import sys

    from lab.stack import REPO_ROOT

    env = {"LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_LOCAL_EMBEDDING": "true",
           "LFG_EMBEDDING_MODEL_DIR": str(tmp_path / "no-model"), "LFG_ROUTER": "tcp/127.0.0.1:9",
           "LFG_PLANNER_HTTP_PORT": "0", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO_ROOT)}
    done = subprocess.run([sys.executable, "-m", "services.planner"], env=env, capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert done.returncode != 0
    assert "planner: invalid configuration: embedding model folder not found" in done.stderr
    assert "no-model" in done.stderr and "Zenoh" not in done.stderr


def test_the_llm_service_scores_clusters_with_the_embedding_model(tmp_path):
    stack = Stack.on_free_ports("itembed", log_dir=tmp_path, env={
        "LFG_PLANNER_POLICY": "lfg", "LFG_PLANNER_SCORES_WAIT_S": "20", "LFG_LLM_VARIANT": "embedding",
        "LFG_LLM_CACHE_PATH": "", "LFG_SIM_ACTION_TIMEOUT_S": "30"})
    with stack:
        stack.ensure(ALL_SERVICES, timeout_s=120)
        session = open_session([stack.router_endpoint], timeout_s=10)
        published: list[Scores] = []
        sub = session.declare_subscriber(key_expr(stack.robot_id, Stream.SCORES),
                                         lambda s: published.append(decode(s.payload.to_bytes(), Scores)))
        try:
            _, result, status = run_episode(session, stack.robot_id, timeout_s=300, world="procedural", seed=4,
                                            max_steps=60)
        finally:
            sub.undeclare()
            session.close()
    answered = [m for m in published if m.episode_id == result.episode_id and m.scores]
    assert answered and all(m.variant == "embedding" and not m.unscored for m in answered)
    for message in answered:
        # rooms mode (the default): each cluster's own calibrated chance, neg its complement
        assert all(0.0 <= s.pos <= 1.0 and s.neg == pytest.approx(1.0 - s.pos) for s in message.scores)
    assert status["llm_requests"] == 0  # no language model was asked
