"""Scoring a cluster set with a language model: the paper's "Scoring Subgoals" and its ablations.

`score(goal, clusters) -> SetScores` is the scorer interface. Variants (paper section 6, table 2):

- ``lfg``: positive and negative prompts, chain-of-thought, n_s samples each; pos(c) and neg(c) are
  the fractions of samples naming c (unusable replies count as naming nothing).
- ``only-positive``, ``no-cot``, ``ask`` (one sample of each prompt), ``greedy`` (one positive
  sample; the planner heads for the cluster it names, LGX-style).
- ``logprobs``: one short yes/no request per cluster, pos = P(yes) and neg = P(no) of the first
  token, normalised over the two (L3MVN-style scoring, which small local models do better).
- ``random``: scores drawn from a generator seeded by (seed, goal, cluster), no model at all.
- ``embedding``: a sentence-embedding model's similarity of the goal to each cluster's labels,
  mapped to poll-like fractions (shared/embedding.py); milliseconds per set, never cached.
- ``lfg-rotated``: lfg, but sample i lists the clusters rotated by i places, so that every cluster
  takes every place about equally often. Small models vote by place in the list (`lfg llm-bias`
  shows it); rotating spreads that bias evenly over the clusters instead of always on the same ones.

A prompt whose samples all failed or none kept the answer format leaves every cluster unscored,
so the planner falls back to FBE for them. Only complete answers go to the cache.
"""

from __future__ import annotations

import asyncio
import hashlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from services.llm.backends import ChatReply, ChatRequest, LlmError, OpenAIChatClient
from services.llm.cache import AnswerCache, cache_key
from services.llm.parsing import ParsedReply, parse_reply, poll_fractions, unrotated, yes_probability
from services.llm.prompts import PROMPT_VERSION, ClusterDescription, Polarity, polling_messages, yes_no_messages
from shared.embedding import EmbeddingScorer

NO_COT_MAX_TOKENS = 24
LOGPROB_CANDIDATES = 10
REASONING_CHARS = 400


@dataclass(frozen=True)
class VariantSpec:
    kind: Literal["poll", "logprobs", "random", "embedding"]
    polarities: tuple[Polarity, ...] = ()
    chain_of_thought: bool = True
    samples: int | None = None  # None: the configured n_s
    rotate: bool = False  # sample i shows the clusters rotated by i places (see lfg-rotated)


VARIANTS: dict[str, VariantSpec] = {
    "lfg": VariantSpec("poll", ("positive", "negative")),
    "only-positive": VariantSpec("poll", ("positive",)),
    "no-cot": VariantSpec("poll", ("positive", "negative"), chain_of_thought=False),
    "ask": VariantSpec("poll", ("positive", "negative"), samples=1),
    "greedy": VariantSpec("poll", ("positive",), samples=1),
    "logprobs": VariantSpec("logprobs"),
    "random": VariantSpec("random"),
    "embedding": VariantSpec("embedding"),
    "lfg-rotated": VariantSpec("poll", ("positive", "negative"), rotate=True),
}
NEEDS_CHAT_MODEL = ("poll", "logprobs")


@dataclass
class SetScores:
    """The answer for one cluster set, aligned with the descriptions it was asked about."""

    keys: list[str]
    pos: list[float | None]
    neg: list[float | None]
    reasonings: list[str] = field(default_factory=list)
    requests: int = 0
    tokens: int = 0
    cached: bool = False
    latency_s: float = 0.0
    complete: bool = True  # every request got an answer (a model's, however bad): safe to cache

    def scored(self) -> list[tuple[str, float, float]]:
        return [(k, p, n) for k, p, n in zip(self.keys, self.pos, self.neg) if p is not None and n is not None]

    def unscored(self) -> list[str]:
        return [k for k, p, n in zip(self.keys, self.pos, self.neg) if p is None or n is None]


@dataclass(frozen=True)
class SamplingSettings:
    n_samples: int = 10
    temperature: float = 0.8
    max_tokens: int = 160
    seed: int = 0
    reasonings_kept: int = 3


def _no_count(_: str) -> None:
    return None


class ClusterScorer:
    """Scores cluster sets for one variant; `count_reply(status)` and `count_error(reason)` feed counters."""

    def __init__(self, variant: str, client: OpenAIChatClient | None, model_name: str,
                 sampling: SamplingSettings = SamplingSettings(), cache: AnswerCache | None = None,
                 count_reply: Callable[[str], None] = _no_count,
                 count_error: Callable[[str], None] = _no_count, embedder: EmbeddingScorer | None = None) -> None:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
        self.variant = variant
        self.spec = VARIANTS[variant]
        if self.spec.kind in NEEDS_CHAT_MODEL and client is None:
            raise ValueError(f"variant {variant!r} needs a language model client")
        if self.spec.kind == "embedding" and embedder is None:
            raise ValueError("variant 'embedding' needs an embedding model")
        self.client = client
        self.embedder = embedder
        self.model_name = model_name if self.spec.kind != "random" else "none"
        self.sampling = sampling
        self.cache = cache or AnswerCache(None)
        self.count_reply = count_reply
        self.count_error = count_error

    # ------------------------------------------------------------------ cache

    def _key(self, goal: str, clusters: list[ClusterDescription]) -> str:
        s = self.sampling
        return cache_key(prompts=PROMPT_VERSION, goal=goal, variant=self.variant, model=self.model_name,
                         samples=self._samples(), temperature=s.temperature, max_tokens=s.max_tokens, seed=s.seed,
                         clusters=[c.text for c in clusters])

    def cached(self, goal: str, clusters: list[ClusterDescription]) -> SetScores | None:
        """The stored answer for this set, mapped onto these clusters' keys; None if never asked."""
        if self.spec.kind == "embedding":
            return None  # recomputing takes milliseconds
        answer = self.cache.get(self._key(goal, clusters))
        if answer is None or len(answer["pos"]) != len(clusters):
            return None
        return SetScores([c.key for c in clusters], answer["pos"], answer["neg"], answer["reasonings"],
                         cached=True)

    # ------------------------------------------------------------------ scoring

    def _samples(self) -> int:
        return self.spec.samples or self.sampling.n_samples

    async def score(self, goal: str, clusters: list[ClusterDescription]) -> SetScores:
        """The scorer interface: pos/neg for every cluster (None where unscored)."""
        hit = self.cached(goal, clusters)
        return hit if hit is not None else await self.compute(goal, clusters)

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: Callable[[int], None] | None = None) -> SetScores:
        """Ask the model (no cache lookup) and store a complete answer. `on_reply(tokens)` is called as
        each request comes back, so what a set cost is known even if it is cancelled half-way."""
        started = time.perf_counter()
        if self.spec.kind == "random":
            result = self._random(goal, clusters)
        elif self.spec.kind == "embedding":
            result = self._embedding(goal, clusters)
        elif self.spec.kind == "logprobs":
            result = await self._logprobs(goal, clusters, on_reply)
        else:
            result = await self._poll(goal, clusters, on_reply)
        result.latency_s = time.perf_counter() - started
        if result.complete and self.spec.kind != "embedding":
            self.cache.put(self._key(goal, clusters),
                           {"pos": result.pos, "neg": result.neg, "reasonings": result.reasonings},
                           goal=goal, variant=self.variant, model=self.model_name,
                           clusters=[c.text for c in clusters])
        return result

    def _random(self, goal: str, clusters: list[ClusterDescription]) -> SetScores:
        pos, neg = [], []
        for cluster in clusters:
            digest = hashlib.sha256(f"{self.sampling.seed}|{goal}|{cluster.text}".encode()).digest()
            p, n = np.random.default_rng(int.from_bytes(digest[:8], "little")).random(2)
            pos.append(float(p))
            neg.append(float(n))
        return SetScores([c.key for c in clusters], pos, neg)

    def _embedding(self, goal: str, clusters: list[ClusterDescription]) -> SetScores:
        scores = self.embedder.score(goal, [c.labels for c in clusters])
        return SetScores([c.key for c in clusters], list(scores.pos), list(scores.neg))

    async def _ask(self, request: ChatRequest, on_reply: Callable[[int], None] | None) -> ChatReply | LlmError:
        try:
            reply = await self.client.chat(request)
        except LlmError as exc:
            self.count_error(exc.reason)
            return exc
        if on_reply is not None:
            on_reply(reply.total_tokens)
        return reply

    async def _poll(self, goal: str, clusters: list[ClusterDescription],
                    on_reply: Callable[[int], None] | None) -> SetScores:
        s = self.sampling
        n = len(clusters)
        max_tokens = s.max_tokens if self.spec.chain_of_thought else NO_COT_MAX_TOKENS
        shifts = [i % n if self.spec.rotate and n else 0 for i in range(self._samples())]  # n = 0: prompts refuse
        jobs = []
        for p_index, polarity in enumerate(self.spec.polarities):
            for i, shift in enumerate(shifts):
                shown = clusters[shift:] + clusters[:shift]
                messages = polling_messages(goal, shown, polarity, chain_of_thought=self.spec.chain_of_thought)
                # one request per sample, each with its own seed: repeatable, and servers without `n` work
                jobs.append(self._ask(ChatRequest(messages, max_tokens=max_tokens, temperature=s.temperature,
                                                  seed=s.seed + 1000 * p_index + i), on_reply))
        replies = await asyncio.gather(*jobs)
        result = SetScores([c.key for c in clusters], [None] * n, [None] * n)
        per_polarity = self._samples()
        fractions: dict[str, list[float] | None] = {}
        for p_index, polarity in enumerate(self.spec.polarities):
            parsed: list[ParsedReply] = []
            for reply, shift in zip(replies[p_index * per_polarity:(p_index + 1) * per_polarity], shifts):
                if isinstance(reply, LlmError):
                    result.complete = False
                    continue
                result.requests += 1
                result.tokens += reply.total_tokens
                text = reply.texts[0] if reply.texts else ""
                one = parse_reply(text, n)
                self.count_reply(one.status.value)
                parsed.append(unrotated(one, shift, n))
                # a reasoning's "cluster 2" means the second one shown: keep only those shown in the usual order
                if one.usable and one.reasoning and shift == 0 and len(result.reasonings) < s.reasonings_kept:
                    result.reasonings.append(f"{polarity}: {one.reasoning[:REASONING_CHARS]}")
            usable = any(p.usable for p in parsed)
            fractions[polarity] = poll_fractions(parsed, n) if usable else None
        pos = fractions.get("positive")
        neg = fractions["negative"] if "negative" in fractions else [0.0] * n  # only-positive asks none
        if pos is not None and neg is not None:
            result.pos, result.neg = list(pos), list(neg)
        return result

    async def _logprobs(self, goal: str, clusters: list[ClusterDescription],
                        on_reply: Callable[[int], None] | None) -> SetScores:
        s = self.sampling
        jobs = [self._ask(ChatRequest(yes_no_messages(goal, c), max_tokens=1, temperature=0.0, seed=s.seed,
                                      top_logprobs=LOGPROB_CANDIDATES), on_reply) for c in clusters]
        replies = await asyncio.gather(*jobs)
        result = SetScores([c.key for c in clusters], [None] * len(clusters), [None] * len(clusters))
        for i, reply in enumerate(replies):
            if isinstance(reply, LlmError):
                result.complete = False
                continue
            result.requests += 1
            result.tokens += reply.total_tokens
            candidates = reply.first_token_logprobs[0] if reply.first_token_logprobs else []
            p_yes = yes_probability(candidates)
            self.count_reply("ok" if p_yes is not None else "no_yes_no")
            if p_yes is not None:
                result.pos[i], result.neg[i] = p_yes, 1.0 - p_yes
        return result

    def describe(self) -> dict[str, Any]:
        described = {"variant": self.variant, "model": self.model_name, "samples": self._samples(),
                     "prompts": PROMPT_VERSION, "cache_entries": self.cache.size(), "cache_hits": self.cache.hits}
        if self.embedder is not None:
            described["embedding"] = self.embedder.describe()
        return described
