"""A sentence-embedding model's guess whether each cluster is the room where a goal is (the default mode,
``rooms``), or its similarity of the goal to the cluster's labels (``labels``), mapped to pos and neg in
[0, 1] (shared/embedding.py, LFG_EMBEDDING_MODE). Milliseconds per set, so its answers are never cached."""

from __future__ import annotations

from services.llm.prompts import ClusterDescription
from services.llm.scorers.base import OnReply, ScoringTools, SetScores


class EmbeddingSimilarityScorer:
    def __init__(self, tools: ScoringTools) -> None:
        self.tools = tools
        self.samples = tools.sampling.n_samples

    async def compute(self, goal: str, clusters: list[ClusterDescription],
                      on_reply: OnReply | None = None) -> SetScores:
        scores = self.tools.embedder.score(goal, [c.labels for c in clusters])
        return SetScores([c.key for c in clusters], list(scores.pos), list(scores.neg))
