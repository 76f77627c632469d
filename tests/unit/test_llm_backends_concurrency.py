"""OpenAIChatClient (services/llm/backends.py) under concurrent use against the real scripted HTTP server
(lab/scripted_llm.py): cancellation, the concurrency cap, backoff outside the semaphore, clients used from
other threads' loops; and the scripted server itself (its routes, stopping while a request sleeps)."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable, Iterator

import httpx
import prometheus_client
import pytest

from lab.scripted_llm import Script, ScriptedLLMServer
from services.llm.backends import ChatReply, ChatRequest
from tests.unit.scripted_chat import MESSAGES, chat_once, make_client, run_with


@pytest.fixture
def server() -> Iterator[ScriptedLLMServer]:
    with ScriptedLLMServer() as running:
        yield running


# ------------------------------------------------------------------------------------------ concurrency


async def wait_until(condition: Callable[[], bool], deadline_s: float = 5.0) -> None:
    deadline = time.monotonic() + deadline_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached before the deadline")
        await asyncio.sleep(0.01)


def test_cancelling_a_slow_chat_abandons_it(server: ScriptedLLMServer) -> None:
    server.script = Script(delay_s=30.0)
    registry = prometheus_client.CollectorRegistry()
    client = make_client(server.base_url, registry=registry)

    async def work() -> ChatReply:
        task = asyncio.create_task(client.chat(ChatRequest(MESSAGES)))
        await wait_until(lambda: server.in_flight == 1)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        server.script = Script()  # the abandoned handler is still asleep; the server must keep serving
        return await client.chat(ChatRequest(MESSAGES))

    reply = run_with(client, work)
    assert reply.texts == ["Reasoning: scripted reply.\nAnswer: 1"]
    stats = client.stats()
    assert stats["cancelled"] == 1 and stats["failures"] == {} and stats["ok"] == 1
    assert registry.get_sample_value("lfg_llm_requests_total", {"outcome": "cancelled"}) == 1


@pytest.mark.parametrize(("concurrency", "expected_peak"), [(2, 2), (5, 5)])
def test_concurrency_cap_bounds_requests_in_flight(server: ScriptedLLMServer, concurrency: int,
                                                   expected_peak: int) -> None:
    server.script = Script(delay_s=0.3)
    client = make_client(server.base_url, concurrency=concurrency)

    async def work() -> list[ChatReply]:
        return await asyncio.gather(*(client.chat(ChatRequest(MESSAGES)) for _ in range(5)))

    replies = run_with(client, work)
    assert len(replies) == 5 and server.request_count == 5
    if concurrency < 5:
        assert server.max_in_flight == expected_peak
    else:  # the control: without a tighter cap the server does see more than 2 at once
        assert server.max_in_flight > 2


def test_semaphore_is_not_held_during_backoff(server: ScriptedLLMServer) -> None:
    server.script = Script(fail_first=1, fail_status=500)
    client = make_client(server.base_url, concurrency=1, backoff_s=30.0)

    async def work() -> ChatReply:
        backoff_started = asyncio.Event()
        release = asyncio.Event()

        async def held_sleep(seconds: float) -> None:
            backoff_started.set()
            await release.wait()

        client._sleep = held_sleep
        first = asyncio.create_task(client.chat(ChatRequest(MESSAGES)))
        await backoff_started.wait()
        second = await asyncio.wait_for(client.chat(ChatRequest(MESSAGES)), 10)  # stuck if the slot were held
        release.set()
        await first
        return second

    assert run_with(client, work).attempts == 1
    assert server.request_count == 3


def test_client_built_in_one_thread_works_in_other_loops(server: ScriptedLLMServer) -> None:
    client = make_client(server.base_url)
    results: list[list[str]] = []

    def in_thread() -> None:
        results.append(run_with(client, lambda: client.chat(ChatRequest(MESSAGES))).texts)

    worker = threading.Thread(target=in_thread)
    worker.start()
    worker.join(timeout=10)
    assert results and results[0][0].startswith("Reasoning")
    assert chat_once(client).attempts == 1  # a second, different loop in this thread
    assert client.stats()["ok"] == 2


# ------------------------------------------------------------------------------------------ the scripted server


def test_scripted_server_routes(server: ScriptedLLMServer) -> None:
    root = server.base_url.removesuffix("/v1")
    with httpx.Client(timeout=5) as http:
        assert http.get(f"{root}/health").json() == {"status": "ok"}
        assert http.get(f"{server.base_url}/models").json()["data"][0]["id"] == "scripted"
        assert http.get(f"{root}/nowhere").status_code == 404
        assert http.post(f"{server.base_url}/completions", json={}).status_code == 404
        assert http.post(f"{server.base_url}/chat/completions", content=b"{not json").status_code == 400
        echoed = http.post(f"{server.base_url}/chat/completions", json={"model": "m1", "messages": MESSAGES})
    assert echoed.json()["model"] == "m1"
    assert server.request_count == 1


def test_scripted_server_stops_while_a_request_sleeps() -> None:
    server = ScriptedLLMServer(Script(delay_s=60.0)).start()
    url = f"{server.base_url}/chat/completions"
    outcome: list[str] = []

    def slow_client() -> None:
        try:
            outcome.append(str(httpx.post(url, json={"messages": MESSAGES}, timeout=70).status_code))
        except httpx.HTTPError as exc:  # the stopping server hangs up instead of answering
            outcome.append(type(exc).__name__)

    client_thread = threading.Thread(target=slow_client, daemon=True)
    client_thread.start()
    deadline = time.monotonic() + 5
    while server.in_flight == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.in_flight == 1
    stopper = threading.Thread(target=server.stop)
    stopper.start()
    stopper.join(timeout=5)
    assert not stopper.is_alive()
    client_thread.join(timeout=5)
    assert outcome and outcome[0] != "200"
    server.stop()  # idempotent
