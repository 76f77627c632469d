"""What every scorer shares: the answer for one cluster set, the sampling settings, and the tools a scorer
may use (the chat client, the embedding model, the reply counters)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

from services.llm.backends import ChatReply, ChatRequest, LlmError, OpenAIChatClient
from services.llm.prompts import ClusterDescription
from shared.embedding import EmbeddingScorer

OnReply = Callable[[int, int], None]  # called with a reply's prompt and completion tokens as each comes back


@dataclass
class SetScores:
    """The answer for one cluster set, aligned with the descriptions it was asked about."""

    keys: list[str]
    pos: list[float | None]
    neg: list[float | None]
    reasonings: list[str] = field(default_factory=list)
    requests: int = 0
    tokens: int = 0  # prompt and completion
    prompt_tokens: int = 0
    cached: bool = False
    latency_s: float = 0.0
    complete: bool = True  # every request got an answer (a model's, however bad): safe to cache

    @classmethod
    def empty(cls, clusters: list[ClusterDescription]) -> SetScores:
        """Every cluster unscored, to be filled in."""
        return cls([c.key for c in clusters], [None] * len(clusters), [None] * len(clusters))

    def scored(self) -> list[tuple[str, float, float]]:
        return [(k, p, n) for k, p, n in zip(self.keys, self.pos, self.neg) if p is not None and n is not None]

    def unscored(self) -> list[str]:
        return [k for k, p, n in zip(self.keys, self.pos, self.neg) if p is None or n is None]

    def count(self, reply: ChatReply) -> None:
        """What one request cost."""
        self.requests += 1
        self.tokens += reply.total_tokens
        self.prompt_tokens += reply.prompt_tokens


@dataclass(frozen=True)
class SamplingSettings:
    n_samples: int = 10
    temperature: float = 0.8
    max_tokens: int = 160
    seed: int = 0
    reasonings_kept: int = 3
    # samples of one prompt asked in one request (`n`): the prompt is read, and paid for, once
    samples_per_request: int = 1


def uncounted(_: str) -> None:
    return None


@dataclass
class ScoringTools:
    """What a scorer may use. `count_reply(status)` and `count_error(reason)` feed the service's counters."""

    sampling: SamplingSettings = SamplingSettings()
    client: OpenAIChatClient | None = None
    embedder: EmbeddingScorer | None = None
    count_reply: Callable[[str], None] = uncounted
    count_error: Callable[[str], None] = uncounted

    async def ask(self, request: ChatRequest, on_reply: OnReply | None) -> ChatReply | LlmError:
        """One chat request; a failure after the client's retries is counted and returned, not raised."""
        try:
            reply = await self.client.chat(request)
        except LlmError as exc:
            self.count_error(exc.reason)
            return exc
        if on_reply is not None:
            on_reply(reply.prompt_tokens, reply.completion_tokens)
        return reply


class Scorer(Protocol):
    """The scorer interface: pos/neg for every cluster of a set (None where unscored)."""

    samples: int  # samples per prompt, part of the answer cache's key

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores: ...
