"""A scorer's knowledge apart from any path: every house's objects, clustered as the mapping service would,
scored for each goal category the house holds and paired with the truth (`lfg score-auc`).

The episode rows' score audit pairs the scores a run happened to publish with the truth, and the clusters a
run scores depend on where the planner went, which the scores steered (docs/evaluation.md, "Score AUC"):
even random scores rank above chance there. Here the cluster sets come from the world alone, so random
lands at 0.5 and a noisy oracle at the AUC it was built for.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from lab.eval.jobs import EvalError, EvalMethod
from lab.eval.stats import score_auc
from lab.methods import ORACLE_METHODS, ORACLES, method
from lab.oracle import ORACLE_RADIUS_M, oracle_answer, oracle_scores
from services.llm.prompts import describe_clusters
from services.llm.scorer import ClusterScorer
from services.llm.scorers import scorer_row
from services.mapping.clusters import cluster_instances
from services.mapping.instances import ObjectInstance
from services.sim.episodes import GOAL_CATEGORIES, goal_mask
from services.sim.world import World
from shared.embedding import EmbeddingScorer
from shared.geometry import CameraModel
from shared.messages import ClusterInfo


@dataclass(frozen=True)
class ReplaySet:
    """One house's clusters for one goal: the goal category's own objects left out, as a robot that sees the
    goal heads for it instead of asking about clusters."""

    house: str
    goal: str
    clusters: list[ClusterInfo]
    truth: np.ndarray  # per cluster: 1 in a room with a visible goal instance or near one


def instance_centres(world: World) -> dict[int, tuple[float, float]]:
    """The centre of each object instance's cells, in world metres (one pass over the raster)."""
    ids = world.surface.ravel()
    on_object = ids >= 1
    rows, cols = np.divmod(np.flatnonzero(on_object), world.grid.cols)
    length = int(ids.max()) + 1 if on_object.any() else 1
    counts = np.bincount(ids[on_object], minlength=length)
    row_sum = np.bincount(ids[on_object], weights=rows, minlength=length)
    col_sum = np.bincount(ids[on_object], weights=cols, minlength=length)
    centres = {}
    for instance_id in world.instances:
        if instance_id < length and counts[instance_id]:
            x, y = world.grid.cell_to_world(row_sum[instance_id] / counts[instance_id],
                                            col_sum[instance_id] / counts[instance_id])
            centres[instance_id] = (float(x), float(y))
    return centres


def replay_sets(house: str, world: World, threshold_m: float, camera: CameraModel | None) -> list[ReplaySet]:
    """Per goal category with a goal instance the camera can see, the house's other objects clustered."""
    centres = instance_centres(world)
    sets = []
    for goal in GOAL_CATEGORIES:
        if not goal_mask(world, goal, camera).any():
            continue
        instances = [ObjectInstance(id=i, label=world.instances[i].category, x_m=x, y_m=y, sightings=1,
                                    last_seen_step=0, max_confidence=1.0)
                     for i, (x, y) in centres.items() if world.instances[i].category != goal]
        clusters = [ClusterInfo(id=c.id, key=c.key, labels=list(c.labels), center_x_m=c.center_xy[0],
                                center_y_m=c.center_xy[1], instance_count=len(c.instance_ids))
                    for c in cluster_instances(instances, threshold_m)]
        if clusters:
            centers = np.array([(c.center_x_m, c.center_y_m) for c in clusters])
            sets.append(ReplaySet(house, goal, clusters, oracle_scores(world, goal, centers, ORACLE_RADIUS_M,
                                                                       camera)))
    return sets


class ReplayScorer:
    """pos and neg per cluster of a replay set, for a method that needs no chat model."""

    def __init__(self, chosen: EvalMethod, seed: int = 0) -> None:
        self.chosen = chosen
        self.seed = seed
        self.scorer: ClusterScorer | None = None
        if chosen.name not in ORACLES:
            variant = method(chosen.name).variant
            if variant is None:
                raise EvalError(f"{chosen.label!r} publishes no scores")
            needs = scorer_row(variant).needs
            if needs == "chat":
                raise EvalError(f"{chosen.label!r} needs a chat model, which lfg score-auc does not run")
            self.scorer = ClusterScorer(variant, None, "none",
                                        embedder=EmbeddingScorer() if needs == "embedding" else None)

    def score(self, replay: ReplaySet) -> tuple[np.ndarray, np.ndarray]:
        if self.scorer is None:
            return self._oracle(replay)
        descriptions = describe_clusters(replay.clusters, max_clusters=len(replay.clusters))
        answer = asyncio.run(self.scorer.compute(replay.goal, descriptions))
        by_key = {k: (p, n) for k, p, n in answer.scored()}
        pos_neg = np.array([by_key.get(c.key, (np.nan, np.nan)) for c in replay.clusters], dtype=np.float64)
        return pos_neg[:, 0], pos_neg[:, 1]

    def _oracle(self, replay: ReplaySet) -> tuple[np.ndarray, np.ndarray]:
        return oracle_answer(replay.truth, [c.key for c in replay.clusters], replay.goal,
                             ORACLE_METHODS[self.chosen.name].negatives, self.chosen.target_auc, self.seed)


def replay_rows(method: EvalMethod, sets: Iterable[ReplaySet], seed: int = 0) -> list[dict]:
    """Rows shaped like the eval's, one per replay set, each with its score audit ([truth, pos, neg])."""
    scorer = ReplayScorer(method, seed)
    rows = []
    for replay in sets:
        pos, neg = scorer.score(replay)
        kept = ~np.isnan(pos)
        audit = np.column_stack([replay.truth[kept], pos[kept], neg[kept]]).round(4).tolist()
        rows.append({"method": method.label, "house": replay.house, "goal": replay.goal, "score_audit": audit})
    return rows


def replay_auc(methods: Sequence[EvalMethod], sets: Sequence[ReplaySet], seed: int = 0) -> dict[str, dict]:
    """Per method: the score AUC over every replay set and within sets, with intervals over houses."""
    return {m.label: score_auc(replay_rows(m, sets, seed)) for m in methods}
