"""The language scores of one episode, keyed by cluster content, and the (pos, neg) each cluster gets.

Two sources feed it: the llm service's scores (messages answering one cluster set each) and, in
hybrid mode, the planner's own embedding scores of each new set. Where both exist they are blended
by llm_weight (1: the llm service's replace the embedding scores); a cluster neither has answered
for is unscored (NaN), which h(f) counts as 0, so its frontiers score -dist(f, p) as in FBE.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.planner.scoring import poll_agreement
from shared.messages import Clusters, Scores

MAX_EMBEDDED_LABELS = 10  # per cluster, as the llm service shows them

Score = tuple[float, float]  # (pos, neg)


def combined_scores(llm: Score | None, local: Score | None, llm_weight: float) -> Score | None:
    """Hybrid: the llm service's scores where they exist (blended with the on-robot ones by llm_weight),
    else the on-robot embedding scores, else None (unscored)."""
    if llm is None or local is None:
        return llm if llm is not None else local
    return (llm_weight * llm[0] + (1 - llm_weight) * local[0], llm_weight * llm[1] + (1 - llm_weight) * local[1])


@dataclass(frozen=True)
class ClusterScores:
    """The clusters of a step as h(f) takes them: centres [C, 2] (m) with pos, neg [C], NaN where unscored, and
    the agreement of the episode's two polls so far (ScoreBook.poll_agreement)."""

    centers: np.ndarray
    pos: np.ndarray
    neg: np.ndarray
    agreement: float = 1.0

    @classmethod
    def none(cls) -> ClusterScores:
        return cls(np.empty((0, 2)), np.empty(0), np.empty(0))


@dataclass(frozen=True)
class EmbeddingRequest:
    """A new cluster set for the on-robot embedding scorer: one entry per cluster key, sorted, as the llm
    service asks (clusters with the same key share scores), each with at most MAX_EMBEDDED_LABELS labels."""

    set_key: str
    goal: str
    keys: list[str]
    labels: list[list[str]]


@dataclass(kw_only=True)
class ScoreBook:
    """scores: cluster key -> the llm service's (pos, neg); local_scores: cluster key -> the on-robot
    embedding's; answered_sets / locally_scored_sets: Clusters.set_key() values each source has scored.

    Keys of clusters that no longer exist are kept but never looked up: only current clusters are.
    """

    scores: dict[str, Score] = field(default_factory=dict)
    local_scores: dict[str, Score] = field(default_factory=dict)
    answered_sets: set[str] = field(default_factory=set)
    locally_scored_sets: set[str] = field(default_factory=set)
    llm_requests: int = 0
    llm_tokens: int = 0

    def take(self, message: Scores) -> None:
        """Record the llm service's answer for one cluster set."""
        for score in message.scores:
            self.scores[score.key] = (score.pos, score.neg)
        self.answered_sets.add(message.set_key)
        self.llm_requests += message.llm_requests
        self.llm_tokens += message.llm_tokens

    def awaits_scores(self, clusters: Clusters | None) -> bool:
        """Whether a lockstep step with these clusters still waits for their scores: a set with a goal and
        clusters that no llm answer covers yet. Sets seen before, and steps without clusters, go on."""
        if clusters is None or not clusters.clusters or clusters.goal_category is None:
            return False
        return clusters.set_key() not in self.answered_sets

    def embedding_request(self, clusters: Clusters) -> EmbeddingRequest | None:
        """What the on-robot embedding scorer should score for this set; None for a set it has scored, an
        empty one, or one without a goal."""
        if clusters.goal_category is None or not clusters.clusters:
            return None
        set_key = clusters.set_key()
        if set_key in self.locally_scored_sets:
            return None
        labels = {c.key: sorted(set(c.labels))[:MAX_EMBEDDED_LABELS] for c in clusters.clusters}
        keys = sorted(labels)
        return EmbeddingRequest(set_key, clusters.goal_category, keys, [labels[k] for k in keys])

    def take_local(self, request: EmbeddingRequest, pos: list[float], neg: list[float]) -> None:
        """Record the embedding scorer's (pos, neg) for request.keys, in their order."""
        self.local_scores.update({k: (p, n) for k, p, n in zip(request.keys, pos, neg)})
        self.locally_scored_sets.add(request.set_key)

    def cluster_scores(self, clusters: Clusters | None, llm_weight: float) -> ClusterScores:
        """The clusters' centres with their blended (pos, neg); NaN marks a cluster no source answered for."""
        if clusters is None:  # a step decided on timeout without its clusters
            return ClusterScores.none()
        n = len(clusters.clusters)
        centers = np.array([(c.center_x_m, c.center_y_m) for c in clusters.clusters], dtype=np.float64).reshape(n, 2)
        pos = np.full(n, np.nan)
        neg = np.full(n, np.nan)
        for i, cluster in enumerate(clusters.clusters):
            both = combined_scores(self.scores.get(cluster.key), self.local_scores.get(cluster.key), llm_weight)
            if both is not None:
                pos[i], neg[i] = both
        return ClusterScores(centers, pos, neg, self.poll_agreement(llm_weight))

    def poll_agreement(self, llm_weight: float) -> float:
        """scoring.poll_agreement over every cluster scored this episode, those that have since gained a label
        included: each is one more answer of the same polls, so the evidence grows with the episode."""
        keys = sorted(self.scores.keys() | self.local_scores.keys())  # sorted: the same sums in the same order
        scored = [combined_scores(self.scores.get(k), self.local_scores.get(k), llm_weight) for k in keys]
        scored = [s for s in scored if s is not None]
        if not scored:
            return 1.0
        pos, neg = np.array(scored, dtype=np.float64).T
        return poll_agreement(pos, neg)

    def listing(self, llm_weight: float, limit: int) -> list[dict[str, Any]]:
        """Every key's scores in use and their source (llm, embedding or both), sorted by key, at most limit.

        Reads copies: another thread may be adding scores meanwhile."""
        remote, local = dict(self.scores), dict(self.local_scores)
        rows = []
        for key in sorted(set(remote) | set(local))[:limit]:
            pos, neg = combined_scores(remote.get(key), local.get(key), llm_weight)
            source = "both" if key in remote and key in local else "llm" if key in remote else "embedding"
            rows.append({"key": key, "source": source, "pos": pos, "neg": neg})
        return rows
