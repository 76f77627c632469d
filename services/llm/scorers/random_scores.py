"""Scores that know nothing, for the benchmark's control: drawn from a generator seeded by (seed, goal,
cluster), so that a cluster keeps its draw wherever and whenever it is asked about. No model at all."""

from __future__ import annotations

import hashlib

import numpy as np

from services.llm.prompts import ClusterDescription
from services.llm.scorers.base import OnReply, ScoringTools, SetScores


def rng_for(text: str) -> np.random.Generator:
    """A generator seeded by a text: the same text always draws the same numbers."""
    digest = hashlib.sha256(text.encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


class RandomScorer:
    def __init__(self, tools: ScoringTools) -> None:
        self.tools = tools
        self.samples = tools.sampling.n_samples

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores:
        pos, neg = [], []
        for cluster in clusters:
            p, n = rng_for(f"{self.tools.sampling.seed}|{goal}|{cluster.text}").random(2)
            pos.append(float(p))
            neg.append(float(n))
        return SetScores([c.key for c in clusters], pos, neg)
