"""The embedded llama.cpp server (services/llm/embedded.py) with the real SmolLM2-135M model."""

from __future__ import annotations

import asyncio
import importlib.util
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from services.llm.backends import ChatReply, ChatRequest, LlmError, OpenAIChatClient
from services.llm.embedded import EmbeddedLlamaServer, EmbeddedModelError, smollm2_gguf_path

MESSAGES = [{"role": "system", "content": "You help a robot find objects in a house."},
            {"role": "user", "content": "Is a toilet likely to be near a bathtub? Answer Yes or No."}]
N_PARALLEL = 2


def _skip_reason() -> str | None:
    if importlib.util.find_spec("xllamacpp") is None:
        return "xllamacpp (llama.cpp server wheel) is not installed"
    try:
        smollm2_gguf_path()
    except EmbeddedModelError as exc:
        return f"SmolLM2 model not available: {exc}"
    return None


needs_model = pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")


@pytest.fixture(scope="module")
def llama() -> Iterator[EmbeddedLlamaServer]:
    with EmbeddedLlamaServer(n_parallel=N_PARALLEL, ctx_per_slot=1024, n_threads=2) as server:
        yield server


def ask(server: EmbeddedLlamaServer, request: ChatRequest) -> ChatReply:
    async def main() -> ChatReply:
        client = OpenAIChatClient(server.base_url, server.model_name, timeout_s=60, max_retries=0)
        try:
            return await client.chat(request)
        finally:
            await client.aclose()
    return asyncio.run(main())


@needs_model
def test_two_choices_through_the_client(llama: EmbeddedLlamaServer) -> None:
    assert llama.base_url.startswith("http://127.0.0.1:") and llama.base_url.endswith("/v1")
    assert llama.model_name == "SmolLM2-135M-Instruct.Q4_1"
    reply = ask(llama, ChatRequest(MESSAGES, n=2, max_tokens=24, seed=3))
    assert len(reply.texts) == 2
    assert all(isinstance(text, str) and text.strip() for text in reply.texts)
    assert reply.completion_tokens > 0 and reply.prompt_tokens > 0
    assert reply.first_token_logprobs == [[], []]


@needs_model
def test_top_logprobs_returns_candidates(llama: EmbeddedLlamaServer) -> None:
    reply = ask(llama, ChatRequest(MESSAGES, max_tokens=1, temperature=0.0, top_logprobs=5))
    candidates = reply.first_token_logprobs[0]
    assert len(candidates) == 5
    assert all(isinstance(c["token"], str) and c["logprob"] <= 0.0 for c in candidates)
    logprobs = [c["logprob"] for c in candidates]
    assert logprobs == sorted(logprobs, reverse=True)


@needs_model
def test_same_seed_repeats_when_sent_one_at_a_time(llama: EmbeddedLlamaServer) -> None:
    request = ChatRequest(MESSAGES, max_tokens=24, temperature=0.8, seed=1234)
    first, second = ask(llama, request), ask(llama, request)
    assert first.texts == second.texts


@needs_model
def test_more_choices_than_slots_is_a_4xx(llama: EmbeddedLlamaServer) -> None:
    with pytest.raises(LlmError) as caught:
        ask(llama, ChatRequest(MESSAGES, n=N_PARALLEL + 1, max_tokens=4))
    assert caught.value.reason == "http_4xx" and caught.value.status == 400


@needs_model
def test_stop_frees_the_port_and_is_idempotent() -> None:
    server = EmbeddedLlamaServer(n_parallel=1, ctx_per_slot=512, n_threads=1)
    base_url = server.start()
    assert server.start() == base_url  # already running: same server
    root = base_url.removesuffix("/v1")
    assert httpx.get(f"{root}/health", timeout=5).status_code == 200
    server.stop()
    server.stop()
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"{root}/health", timeout=5)
    with pytest.raises(EmbeddedModelError, match="not started"):
        _ = server.base_url


def test_missing_model_file_names_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "model.gguf"
    server = EmbeddedLlamaServer(missing)
    with pytest.raises(EmbeddedModelError, match="not found") as caught:
        server.start()
    assert str(missing) in str(caught.value)
    assert not server.running


def test_file_that_is_not_gguf_is_refused(tmp_path: Path) -> None:
    fake = tmp_path / "model.gguf"
    fake.write_bytes(b"PK\x03\x04 this is a zip, not a model")
    with pytest.raises(EmbeddedModelError, match="not a GGUF") as caught:
        EmbeddedLlamaServer(fake).start()
    assert str(fake) in str(caught.value)


def test_base_url_before_start_is_an_error() -> None:
    with pytest.raises(EmbeddedModelError, match="not started"):
        _ = EmbeddedLlamaServer(Path("/tmp/unused.gguf")).base_url


@pytest.mark.skipif(importlib.util.find_spec("xllamacpp") is None, reason="xllamacpp is not installed")
def test_gguf_magic_but_broken_file_fails_with_a_hint(tmp_path: Path) -> None:
    broken = tmp_path / "truncated.gguf"
    broken.write_bytes(b"GGUF\x03\x00\x00\x00" + b"\x00" * 64)
    with pytest.raises(EmbeddedModelError, match="could not serve") as caught:
        EmbeddedLlamaServer(broken, n_parallel=1, ctx_per_slot=256).start()
    assert str(broken) in str(caught.value)
