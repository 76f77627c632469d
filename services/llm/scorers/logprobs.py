"""Log-probability scoring: one short yes/no question per cluster, pos = P(yes) and neg = P(no) of the first
token, normalised over the two (L3MVN-style; small local models do this better than free-form reasoning)."""

from __future__ import annotations

import asyncio

from services.llm.backends import ChatRequest, LlmError
from services.llm.parsing import yes_probability
from services.llm.prompts import ClusterDescription, yes_no_messages
from services.llm.scorers.base import OnReply, ScoringTools, SetScores

LOGPROB_CANDIDATES = 10


class LogprobScorer:
    def __init__(self, tools: ScoringTools) -> None:
        self.tools = tools
        self.samples = tools.sampling.n_samples

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores:
        seed = self.tools.sampling.seed
        jobs = [self.tools.ask(ChatRequest(yes_no_messages(goal, c), max_tokens=1, temperature=0.0, seed=seed,
                                           top_logprobs=LOGPROB_CANDIDATES), on_reply) for c in clusters]
        replies = await asyncio.gather(*jobs)
        result = SetScores.empty(clusters)
        for i, reply in enumerate(replies):
            if isinstance(reply, LlmError):
                result.complete = False
                continue
            result.count(reply)
            candidates = reply.first_token_logprobs[0] if reply.first_token_logprobs else []
            p_yes = yes_probability(candidates)
            self.tools.count_reply("ok" if p_yes is not None else "no_yes_no")
            if p_yes is not None:
                result.pos[i], result.neg[i] = p_yes, 1.0 - p_yes
        return result
