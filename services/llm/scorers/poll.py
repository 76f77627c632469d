"""Scoring by polling, the paper's "Scoring Subgoals" (docs/method.md, "Polling the language model"): the
positive and the negative question asked n_s times each; pos(c) and neg(c) are the fractions of samples
naming cluster c, and unusable replies count as naming nothing."""

from __future__ import annotations

import asyncio

from services.llm.backends import ChatReply, ChatRequest, LlmError
from services.llm.parsing import ParsedReply, parse_reply, poll_fractions, unrotated
from services.llm.prompts import ClusterDescription, Polarity, polling_messages
from services.llm.scorers.base import OnReply, ScoringTools, SetScores

NO_COT_MAX_TOKENS = 24
REASONING_CHARS = 400
BOTH: tuple[Polarity, ...] = ("positive", "negative")


class PollScorer:
    """Polls one or both questions. `samples` overrides n_s (ask, greedy: 1); `rotate` shows sample i the
    clusters rotated by i places, so that a model's vote by place in the list spreads over every cluster."""

    def __init__(self, tools: ScoringTools, polarities: tuple[Polarity, ...] = BOTH, chain_of_thought: bool = True,
                 samples: int | None = None, rotate: bool = False) -> None:
        self.tools = tools
        self.polarities = polarities
        self.chain_of_thought = chain_of_thought
        self.samples = samples or tools.sampling.n_samples
        self.rotate = rotate

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores:
        s = self.tools.sampling
        n = len(clusters)
        max_tokens = s.max_tokens if self.chain_of_thought else NO_COT_MAX_TOKENS
        shifts = [i % n if self.rotate and n else 0 for i in range(self.samples)]  # n = 0: prompts refuse
        jobs = []
        for p_index, polarity in enumerate(self.polarities):
            for i, shift in enumerate(shifts):
                shown = clusters[shift:] + clusters[:shift]
                messages = polling_messages(goal, shown, polarity, chain_of_thought=self.chain_of_thought)
                # one request per sample, each with its own seed: repeatable, and servers without `n` work
                jobs.append(self.tools.ask(ChatRequest(messages, max_tokens=max_tokens, temperature=s.temperature,
                                                       seed=s.seed + 1000 * p_index + i), on_reply))
        replies = await asyncio.gather(*jobs)
        result = SetScores.empty(clusters)
        fractions = {polarity: self._fractions(polarity, replies[p * self.samples:(p + 1) * self.samples], shifts,
                                               n, result)
                     for p, polarity in enumerate(self.polarities)}
        pos = fractions.get("positive")
        neg = fractions["negative"] if "negative" in fractions else [0.0] * n  # only-positive asks none
        if pos is not None and neg is not None:
            result.pos, result.neg = list(pos), list(neg)
        return result

    def _fractions(self, polarity: Polarity, replies: list[ChatReply | LlmError], shifts: list[int], n: int,
                   result: SetScores) -> list[float] | None:
        """One question's fractions (None if no sample kept the answer format); tallies into `result`."""
        parsed: list[ParsedReply] = []
        kept = self.tools.sampling.reasonings_kept
        for reply, shift in zip(replies, shifts):
            if isinstance(reply, LlmError):
                result.complete = False
                continue
            result.requests += 1
            result.tokens += reply.total_tokens
            one = parse_reply(reply.texts[0] if reply.texts else "", n)
            self.tools.count_reply(one.status.value)
            parsed.append(unrotated(one, shift, n))
            # a reasoning's "cluster 2" means the second one shown: keep only those shown in the usual order
            if one.usable and one.reasoning and shift == 0 and len(result.reasonings) < kept:
                result.reasonings.append(f"{polarity}: {one.reasoning[:REASONING_CHARS]}")
        return poll_fractions(parsed, n) if any(p.usable for p in parsed) else None
