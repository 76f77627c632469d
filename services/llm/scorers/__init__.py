"""The scorer table: every way the llm service can score a cluster set (paper section 6, table 2), found by
name. A new scorer is one module here and one row below; the llm service's settings (`LFG_LLM_VARIANT`), the
benchmark's method table and its reports all read this table.

- ``lfg``: positive and negative prompts with chain-of-thought, n_s samples each.
- ``only-positive``, ``no-cot``, ``ask`` (one sample of each prompt): the paper's ablations.
- ``greedy``: one positive sample; the planner heads for the cluster it names (LGX-style).
- ``logprobs``: a yes/no question per cluster scored by the first token's log-probabilities.
- ``random``: scores that know nothing, no model at all.
- ``embedding``: sentence-embedding similarity of the goal to each cluster's labels.
- ``lfg-rotated``: lfg with sample i showing the clusters rotated by i places (`lfg llm-bias` shows why).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Literal

from services.llm.scorers.base import Scorer, ScoringTools
from services.llm.scorers.embedding import EmbeddingSimilarityScorer
from services.llm.scorers.logprobs import LogprobScorer
from services.llm.scorers.poll import PollScorer
from services.llm.scorers.random_scores import RandomScorer
from shared.config import PlannerPolicy

ReportTable = Literal["main", "ablation", "other"]


@dataclass(frozen=True)
class ScorerRow:
    """A scorer, with what the service needs to run it and what the benchmark needs to compare it."""

    factory: Callable[[ScoringTools], Scorer]
    needs: Literal["chat", "embedding"] | None  # a chat model endpoint, the embedding model, or nothing
    policy: PlannerPolicy = "lfg"  # how the planner uses these scores in the method of the same name
    table: ReportTable = "other"  # where the reports list that method: the paper's table 1, table 2, or after
    paper_hm3d: dict[str, float] = field(default_factory=dict)  # the paper's HM3D success/SPL (%), for reference
    cacheable: bool = True  # answers worth keeping in the answer cache


SCORERS: dict[str, ScorerRow] = {
    "greedy": ScorerRow(partial(PollScorer, polarities=("positive",), samples=1), "chat", policy="greedy",
                        table="main", paper_hm3d={"success": 54.4, "spl": 26.9}),
    "lfg": ScorerRow(PollScorer, "chat", table="main", paper_hm3d={"success": 68.9, "spl": 36.0}),
    "embedding": ScorerRow(EmbeddingSimilarityScorer, "embedding", table="main", cacheable=False),
    "only-positive": ScorerRow(partial(PollScorer, polarities=("positive",)), "chat", table="ablation",
                               paper_hm3d={"success": 64.2}),
    "no-cot": ScorerRow(partial(PollScorer, chain_of_thought=False), "chat", table="ablation",
                        paper_hm3d={"success": 62.3}),
    "ask": ScorerRow(partial(PollScorer, samples=1), "chat", table="ablation", paper_hm3d={"success": 62.4}),
    "random": ScorerRow(RandomScorer, None, table="ablation", paper_hm3d={"success": 61.1}),
    "logprobs": ScorerRow(LogprobScorer, "chat", table="ablation", paper_hm3d={"success": 60.4}),
    "lfg-rotated": ScorerRow(partial(PollScorer, rotate=True), "chat"),
}


def scorer_row(name: str) -> ScorerRow:
    try:
        return SCORERS[name]
    except KeyError:
        raise ValueError(f"unknown variant {name!r}; known: {', '.join(SCORERS)}") from None
