"""Calling OpenAIChatClient (services/llm/backends.py) against the scripted HTTP server
(lab/scripted_llm.py) in the backend tests: one event loop per call, the client closed inside it."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

from services.llm.backends import ChatReply, ChatRequest, OpenAIChatClient

MESSAGES = [{"role": "system", "content": "You guide a robot."},
            {"role": "user", "content": "Which cluster has the bed?"}]


def make_client(server_url: str, **kwargs: Any) -> OpenAIChatClient:
    options: dict[str, Any] = {"timeout_s": 5.0, "max_retries": 3, "backoff_s": 0.0}
    options.update(kwargs)
    return OpenAIChatClient(server_url, "scripted-model", **options)


def run_with(client: OpenAIChatClient, work: Callable[[], Awaitable[Any]]) -> Any:
    """One event loop per test, and the client closed inside it."""
    async def main() -> Any:
        try:
            return await work()
        finally:
            await client.aclose()
    return asyncio.run(main())


def chat_once(client: OpenAIChatClient, request: ChatRequest | None = None) -> ChatReply:
    return run_with(client, lambda: client.chat(request or ChatRequest(MESSAGES)))
