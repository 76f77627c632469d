"""The llm service's scorer: a scorer from the table (services/llm/scorers) behind the answer cache.

`score(goal, clusters) -> SetScores` is the scorer interface. A prompt whose samples all failed or none kept
the answer format leaves every cluster unscored, so the planner falls back to FBE for them. Only complete
answers go to the cache.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from services.llm.backends import OpenAIChatClient
from services.llm.cache import AnswerCache, cache_key
from services.llm.prompts import PROMPT_VERSION, ClusterDescription
from services.llm.scorers import scorer_row
from services.llm.scorers.base import OnReply, SamplingSettings, ScoringTools, SetScores, uncounted
from shared.embedding import EmbeddingScorer


class ClusterScorer:
    """Scores cluster sets for one variant; `count_reply(status)` and `count_error(reason)` feed counters."""

    def __init__(self, variant: str, client: OpenAIChatClient | None, model_name: str,
                 sampling: SamplingSettings = SamplingSettings(), cache: AnswerCache | None = None,
                 count_reply: Callable[[str], None] = uncounted,
                 count_error: Callable[[str], None] = uncounted, embedder: EmbeddingScorer | None = None) -> None:
        self.row = scorer_row(variant)
        if self.row.needs == "chat" and client is None:
            raise ValueError(f"variant {variant!r} needs a language model client")
        if self.row.needs == "embedding" and embedder is None:
            raise ValueError(f"variant {variant!r} needs an embedding model")
        self.variant = variant
        self.embedder = embedder
        self.model_name = model_name if self.row.needs else "none"
        self.sampling = sampling
        self.cache = cache or AnswerCache(None)
        self.method = self.row.factory(ScoringTools(sampling, client, embedder, count_reply, count_error))

    def _key(self, goal: str, clusters: list[ClusterDescription]) -> str:
        s = self.sampling
        return cache_key(prompts=PROMPT_VERSION, goal=goal, variant=self.variant, model=self.model_name,
                         samples=self.method.samples, temperature=s.temperature, max_tokens=s.max_tokens, seed=s.seed,
                         clusters=[c.text for c in clusters])

    def cached(self, goal: str, clusters: list[ClusterDescription]) -> SetScores | None:
        """The stored answer for this set, mapped onto these clusters' keys; None if never asked."""
        if not self.row.cacheable:
            return None
        answer = self.cache.get(self._key(goal, clusters))
        if answer is None or len(answer["pos"]) != len(clusters):
            return None
        return SetScores([c.key for c in clusters], answer["pos"], answer["neg"], answer["reasonings"],
                         cached=True)

    async def score(self, goal: str, clusters: list[ClusterDescription]) -> SetScores:
        """The scorer interface: pos/neg for every cluster (None where unscored)."""
        hit = self.cached(goal, clusters)
        return hit if hit is not None else await self.compute(goal, clusters)

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores:
        """Ask the scorer (no cache lookup) and store a complete answer. `on_reply(tokens)` is called as
        each request comes back, so what a set cost is known even if it is cancelled half-way."""
        started = time.perf_counter()
        result = await self.method.compute(goal, clusters, on_reply)
        result.latency_s = time.perf_counter() - started
        if result.complete and self.row.cacheable:
            self.cache.put(self._key(goal, clusters),
                           {"pos": result.pos, "neg": result.neg, "reasonings": result.reasonings},
                           goal=goal, variant=self.variant, model=self.model_name,
                           clusters=[c.text for c in clusters])
        return result

    def describe(self) -> dict[str, Any]:
        described = {"variant": self.variant, "model": self.model_name, "samples": self.method.samples,
                     "prompts": PROMPT_VERSION, "cache_entries": self.cache.size(), "cache_hits": self.cache.hits}
        if self.embedder is not None:
            described["embedding"] = self.embedder.describe()
        return described
