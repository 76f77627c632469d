"""Scoring by polling, the paper's "Scoring Subgoals" (docs/method.md, "Polling the language model"): the
positive and the negative question asked n_s times each; pos(c) and neg(c) are the fractions of samples
naming cluster c, and unusable replies count as naming nothing."""

from __future__ import annotations

import asyncio

from services.llm.backends import ChatRequest, LlmError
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
        n = len(clusters)
        shifts = [i % n if self.rotate and n else 0 for i in range(self.samples)]  # n = 0: prompts refuse
        samples = await asyncio.gather(*(self._samples(goal, clusters, polarity, p_index, shifts, on_reply)
                                         for p_index, polarity in enumerate(self.polarities)))
        result = SetScores.empty(clusters)
        fractions = {}
        for polarity, (texts, replies) in zip(self.polarities, samples):
            for reply in replies:
                if isinstance(reply, LlmError):
                    result.complete = False
                else:
                    result.count(reply)
            fractions[polarity] = self._fractions(polarity, texts, shifts, n, result)
        pos = fractions.get("positive")
        neg = fractions["negative"] if "negative" in fractions else [0.0] * n  # only-positive asks none
        if pos is not None and neg is not None:
            result.pos, result.neg = list(pos), list(neg)
        return result

    async def _samples(self, goal: str, clusters: list[ClusterDescription], polarity: Polarity, p_index: int,
                       shifts: list[int], on_reply: OnReply | None) -> tuple[list[str | None], list]:
        """The sample texts of one question (None where no reply came), and the replies they came in.

        Samples that see the same prompt go together, up to `samples_per_request` a request (`n`): the model
        reads the prompt once for all of them. A server that returns fewer choices than asked (one without
        `n`) is asked again for the rest, so the poll always has its n_s samples."""
        s = self.tools.sampling
        max_tokens = s.max_tokens if self.chain_of_thought else NO_COT_MAX_TOKENS
        per_request = 1 if self.rotate else max(1, s.samples_per_request)
        groups = [list(range(start, min(start + per_request, len(shifts))))
                  for start in range(0, len(shifts), per_request)]

        async def group(indices: list[int]) -> tuple[list[str | None], list]:
            shift = shifts[indices[0]]
            shown = clusters[shift:] + clusters[:shift]
            messages = polling_messages(goal, shown, polarity, chain_of_thought=self.chain_of_thought)
            texts: list[str | None] = []
            replies: list = []
            while len(texts) < len(indices):
                # each request its own seed: repeatable, and distinct samples however they are grouped
                seed = s.seed + 1000 * p_index + indices[len(texts)]
                reply = await self.tools.ask(ChatRequest(messages, n=len(indices) - len(texts), max_tokens=max_tokens,
                                                         temperature=s.temperature, seed=seed), on_reply)
                replies.append(reply)
                if isinstance(reply, LlmError) or not reply.texts:
                    texts += [None] * (len(indices) - len(texts))
                    break
                texts += reply.texts[: len(indices) - len(texts)]
            return texts, replies

        done = await asyncio.gather(*(group(indices) for indices in groups))
        return [t for texts, _ in done for t in texts], [r for _, replies in done for r in replies]

    def _fractions(self, polarity: Polarity, texts: list[str | None], shifts: list[int], n: int,
                   result: SetScores) -> list[float] | None:
        """One question's fractions (None if no sample kept the answer format); tallies into `result`."""
        parsed: list[ParsedReply] = []
        kept = self.tools.sampling.reasonings_kept
        for text, shift in zip(texts, shifts):
            if text is None:
                continue
            one = parse_reply(text, n)
            self.tools.count_reply(one.status.value)
            parsed.append(unrotated(one, shift, n))
            # a reasoning's "cluster 2" means the second one shown: keep only those shown in the usual order
            if one.usable and one.reasoning and shift == 0 and len(result.reasonings) < kept:
                result.reasonings.append(f"{polarity}: {one.reasoning[:REASONING_CHARS]}")
        return poll_fractions(parsed, n) if any(p.usable for p in parsed) else None
