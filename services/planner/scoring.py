"""h(f), the frontier heuristic of the paper's algorithm "Instantiating LFG" (docs/method.md,
"The heuristic h(f)").

For each frontier f with nearest object cluster c: h(f) = w_pos pos(c) - w_neg neg(c) - dist(f, p)
when c lies within delta of f, else -dist(f, p); the planner goes to argmax h. dist(f, p) is the
geodesic distance from the agent p to the nearest reachable cell of f (pathing.DistanceField);
the cluster association uses straight-line distance from that cell to the cluster centre, as the
paper's getClosestCluster does. With no clusters, or clusters the LLM has not scored yet (pos =
neg = NaN, counted as 0), argmax h is the nearest frontier: plain frontier-based exploration.

That is the `paper` rule. The `robust` rule (docs/method.md, "Planner rules") turns the same scores into a
bounded bonus that the search's own evidence can take away: pos draws the robot by where its cluster's pos
lies between the scored clusters' lowest and highest (at most `trust * bonus_m` metres), neg only rules out,
and the trust (memory.py) halves with each cluster that drew the robot off the nearest frontier and turned
out, seen all around, not to hold the goal. Scores that do not tell the clusters apart and rule nothing out
leave nearest-frontier exploration unchanged. The `consensus` rule is the robust one with the trust also scaled
by how well the positive and the negative poll have agreed over the episode (poll_agreement): polls that know
nothing steer nothing.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from services.planner.pathing import DistanceField
from shared.geometry import GridSpec

W_POS = 300.0  # paper, "Instantiating LFG"
W_NEG = 150.0
DELTA_M = 2.0
ROBUST_BONUS_M = 10.0  # at full trust: the bonus of the best-scored cluster's frontiers
TURN_BACK_MIN_SHIFT_M = 1.0  # a target moved less than this is the same place, refined


class ScoringInputError(ValueError):
    """Frontier or cluster arrays that do not fit the scoring contract."""


@dataclass(frozen=True)
class ScoringParams:
    """Weights of the language scores and the cluster association radius delta (paper's values)."""

    w_pos: float = W_POS
    w_neg: float = W_NEG
    delta_m: float = DELTA_M
    rule: str = "paper"  # a row of RULES
    robust_bonus_m: float = ROBUST_BONUS_M
    trust: float = 1.0  # robust: in [0, 1], the search's evidence for the scores so far (memory.py)
    agreement: float = 1.0  # consensus: in [0, 1], how well the episode's two polls agree (scorebook.py)


@dataclass(frozen=True)
class FrontierChoice:
    """The argmax of h over the frontiers, with every frontier's h for logging and plots.

    index: position of the chosen frontier in the input list; target_cell: its reachable cell
    nearest the agent (the subgoal); dist_m: geodesic distance to it; cluster_index: the cluster
    whose scores entered its h (nearest centre within delta), -1 if none; h, frontier_dist_m:
    per frontier, -inf / inf for frontiers with no reachable cell; target_cells: per frontier
    [F, 2], (-1, -1) where unreachable.
    """

    index: int
    target_cell: tuple[int, int]
    dist_m: float
    cluster_index: int
    h: np.ndarray
    frontier_dist_m: np.ndarray
    target_cells: np.ndarray


def frontier_score(dist_m: float, pos: float, neg: float, cluster_dist_m: float,
                   w_pos: float = W_POS, w_neg: float = W_NEG, delta_m: float = DELTA_M) -> float:
    """h(f) of the paper's 'Instantiating LFG' algorithm: language scores count only near a cluster."""
    if cluster_dist_m < delta_m:
        return w_pos * pos - w_neg * neg - dist_m
    return -dist_m


def frontier_scores(dist_m: np.ndarray, pos: np.ndarray, neg: np.ndarray, cluster_dist_m: np.ndarray,
                    params: ScoringParams = ScoringParams(), cluster_pos: np.ndarray | None = None) -> np.ndarray:
    """frontier_score over arrays of frontiers; NaN pos/neg (cluster not scored yet) count as 0.
    (cluster_pos: unused here; the robust rule's reference.)"""
    dist_m = np.asarray(dist_m, dtype=np.float64)
    language = params.w_pos * np.nan_to_num(np.asarray(pos, dtype=np.float64), nan=0.0) \
        - params.w_neg * np.nan_to_num(np.asarray(neg, dtype=np.float64), nan=0.0)
    near = np.asarray(cluster_dist_m, dtype=np.float64) < params.delta_m
    return np.where(near, language, 0.0) - dist_m


def robust_frontier_scores(dist_m: np.ndarray, pos: np.ndarray, neg: np.ndarray, cluster_dist_m: np.ndarray,
                           params: ScoringParams = ScoringParams(), cluster_pos: np.ndarray | None = None
                           ) -> np.ndarray:
    """h(f) = trust bonus_m (draw(f) - w_neg / w_pos out(f)) - dist(f), for f's cluster if scored and within delta
    (draw = out = 0 for the other frontiers). draw in [0, 1] is its pos over the range of cluster_pos, the pos of
    every scored cluster (default: those of the frontiers'), 0 at the lowest and everywhere when they do not
    differ; out = max(0, neg - pos) in [0, 1], what the scores rule out. So argmax h lies at most
    trust * bonus_m (1 + w_neg / w_pos) farther than the nearest frontier."""
    dist_m = np.asarray(dist_m, dtype=np.float64)
    pos, neg = np.asarray(pos, dtype=np.float64), np.asarray(neg, dtype=np.float64)
    scored = np.isfinite(pos) & np.isfinite(neg) & (np.asarray(cluster_dist_m, dtype=np.float64) < params.delta_m)
    reference = pos[scored] if cluster_pos is None else np.asarray(cluster_pos, dtype=np.float64)
    reference = reference[np.isfinite(reference)]
    draw = np.zeros_like(dist_m)
    if reference.size and float(reference.max() - reference.min()) > 0.0:
        low, spread = float(reference.min()), float(reference.max() - reference.min())
        draw[scored] = np.clip((pos[scored] - low) / spread, 0.0, 1.0)
    out = np.where(scored, np.clip(np.nan_to_num(neg - pos), 0.0, 1.0), 0.0)
    return params.trust * params.robust_bonus_m * (draw - params.w_neg / params.w_pos * out) - dist_m


def poll_agreement(pos: np.ndarray, neg: np.ndarray) -> float:
    """How well the positive and the negative poll tell the same story over scored clusters: minus the correlation
    of pos and neg, clipped to [0, 1]. A model that knows says "search here" where it does not say "avoid", so the
    two run opposite (1); polls that know nothing are unrelated (about 0), and ones that favour the same clusters
    in both (a position bias) agree in nothing (0). 1 where there is nothing to disagree about (fewer than two
    scored clusters, or either poll the same for all); 0 from two alone, whose correlation is always +-1 whatever
    the polls know."""
    pos, neg = np.asarray(pos, dtype=np.float64), np.asarray(neg, dtype=np.float64)
    both = np.isfinite(pos) & np.isfinite(neg)
    pos, neg = pos[both], neg[both]
    if pos.size < 2 or np.ptp(pos) == 0.0 or np.ptp(neg) == 0.0:
        return 1.0
    if pos.size == 2:
        return 0.0
    return float(np.clip(-np.corrcoef(pos, neg)[0, 1], 0.0, 1.0))


def consensus_frontier_scores(dist_m: np.ndarray, pos: np.ndarray, neg: np.ndarray, cluster_dist_m: np.ndarray,
                              params: ScoringParams = ScoringParams(), cluster_pos: np.ndarray | None = None
                              ) -> np.ndarray:
    """The robust rule with its trust scaled by params.agreement, the poll_agreement of every score of the episode
    so far (scorebook.py): the robot follows the scores only as far as the two polls agree."""
    return robust_frontier_scores(dist_m, pos, neg, cluster_dist_m,
                                  dataclasses.replace(params, trust=params.trust * params.agreement), cluster_pos)


# the rules that turn language scores into h(f), by PlannerSettings.rule
RULES = {"paper": frontier_scores, "robust": robust_frontier_scores, "consensus": consensus_frontier_scores}


def choose_frontier(
    frontier_cells: list[np.ndarray],
    field: DistanceField,
    spec: GridSpec,
    cluster_centers_xy: np.ndarray,
    cluster_pos: np.ndarray,
    cluster_neg: np.ndarray,
    params: ScoringParams = ScoringParams(),
) -> FrontierChoice | None:
    """argmax_f h(f) (paper, "Instantiating LFG"); None when no frontier has a reachable cell.

    Ties go to the lower frontier index, and within a frontier to its first cell, so the choice is
    deterministic. Every frontier is scored in one vectorised pass over all frontier cells.
    """
    centers, pos, neg = _check_clusters(cluster_centers_xy, cluster_pos, cluster_neg)
    n_frontiers = len(frontier_cells)
    if n_frontiers == 0:
        return None
    frontier_dist, target_cells = _frontier_targets(frontier_cells, field)
    reachable = np.isfinite(frontier_dist)
    if not reachable.any():
        return None

    # getClosestCluster: straight-line from each frontier's target cell to the cluster centres.
    nearest = np.full(n_frontiers, -1, dtype=np.int64)
    cluster_dist = np.full(n_frontiers, np.inf)
    frontier_pos = np.full(n_frontiers, np.nan)
    frontier_neg = np.full(n_frontiers, np.nan)
    if len(centers):
        target_x, target_y = spec.cell_to_world(target_cells[:, 0], target_cells[:, 1])
        gap2 = (target_x[:, None] - centers[None, :, 0]) ** 2 + (target_y[:, None] - centers[None, :, 1]) ** 2
        nearest = np.argmin(gap2, axis=1)
        cluster_dist = np.where(reachable, np.sqrt(gap2[np.arange(n_frontiers), nearest]), np.inf)
        frontier_pos, frontier_neg = pos[nearest], neg[nearest]
    rule = RULES[params.rule]
    h = np.where(reachable, rule(frontier_dist, frontier_pos, frontier_neg, cluster_dist, params, pos), -np.inf)
    index = int(np.argmax(h))  # first maximum: lower index wins ties
    cluster_index = int(nearest[index]) if cluster_dist[index] < params.delta_m else -1
    return FrontierChoice(
        index=index,
        target_cell=(int(target_cells[index, 0]), int(target_cells[index, 1])),
        dist_m=float(frontier_dist[index]),
        cluster_index=cluster_index,
        h=h,
        frontier_dist_m=frontier_dist,
        target_cells=target_cells,
    )


def choose_frontier_toward_cluster(
    frontier_cells: list[np.ndarray],
    field: DistanceField,
    spec: GridSpec,
    cluster_centers_xy: np.ndarray,
    cluster_pos: np.ndarray,
) -> FrontierChoice | None:
    """The Greedy LLM baseline (LGX-style, paper table 1): head for the cluster the model named most
    often, through the reachable frontier nearest to it; plain FBE when no cluster was named.

    h is minus the straight-line distance from each frontier's target cell to that cluster.
    """
    pos = np.nan_to_num(np.asarray(cluster_pos, dtype=np.float64).reshape(-1), nan=0.0)
    centers, _, _ = _check_clusters(cluster_centers_xy, pos, pos)
    if not len(pos) or pos.max() <= 0.0:
        return choose_frontier(frontier_cells, field, spec, np.empty((0, 2)), np.empty(0), np.empty(0))
    named = int(np.argmax(pos))
    if not frontier_cells:
        return None
    frontier_dist, target_cells = _frontier_targets(frontier_cells, field)
    reachable = np.isfinite(frontier_dist)
    if not reachable.any():
        return None
    target_x, target_y = spec.cell_to_world(target_cells[:, 0], target_cells[:, 1])
    gap = np.hypot(target_x - centers[named, 0], target_y - centers[named, 1])
    h = np.where(reachable, -gap, -np.inf)
    index = int(np.argmax(h))
    return FrontierChoice(index=index, target_cell=(int(target_cells[index, 0]), int(target_cells[index, 1])),
                          dist_m=float(frontier_dist[index]), cluster_index=named, h=h,
                          frontier_dist_m=frontier_dist, target_cells=target_cells)


def turns_back(x_m: float, y_m: float, old_target: tuple[float, float], new_target: tuple[float, float],
               reached_m: float) -> bool:
    """Whether the robot at (x_m, y_m) left an unreached target for one on the other side of it.

    With replanning at every step (tau = 1) that happens when the frontier it drove at is cleared from a
    distance and the next lies behind (FBE does it too), or when the heuristic changes its mind, as
    language scores may when clusters are re-scored; comparing methods on the same episodes shows the
    second.
    """
    old_dx, old_dy = old_target[0] - x_m, old_target[1] - y_m
    if math.hypot(old_dx, old_dy) <= reached_m:
        return False
    if math.hypot(new_target[0] - old_target[0], new_target[1] - old_target[1]) < TURN_BACK_MIN_SHIFT_M:
        return False
    return old_dx * (new_target[0] - x_m) + old_dy * (new_target[1] - y_m) < 0.0


def _frontier_targets(frontier_cells: list[np.ndarray], field: DistanceField) -> tuple[np.ndarray, np.ndarray]:
    """Per frontier: geodesic distance to its cell nearest the agent (inf if none is reachable), and that
    cell [F, 2] ((-1, -1) where unreachable). Ties go to the frontier's first cell."""
    n_frontiers = len(frontier_cells)
    cells, owner = _stack_frontiers(frontier_cells)
    cell_dist = field.distance_at(cells[:, 0], cells[:, 1])
    # sort by (frontier, distance), stable on cell order
    order = np.lexsort((cell_dist, owner))
    first = np.ones(order.size, dtype=bool)
    first[1:] = owner[order][1:] != owner[order][:-1]
    best_cell = order[first]
    frontier_dist = np.full(n_frontiers, np.inf)
    frontier_dist[owner[best_cell]] = cell_dist[best_cell]
    target_cells = np.full((n_frontiers, 2), -1, dtype=np.int64)
    target_cells[owner[best_cell]] = cells[best_cell]
    target_cells[~np.isfinite(frontier_dist)] = -1
    return frontier_dist, target_cells


def _check_clusters(centers_xy: np.ndarray, pos: np.ndarray, neg: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    centers = np.asarray(centers_xy, dtype=np.float64)
    if centers.size == 0:
        centers = centers.reshape(0, 2)
    pos = np.asarray(pos, dtype=np.float64).reshape(-1)
    neg = np.asarray(neg, dtype=np.float64).reshape(-1)
    if centers.ndim != 2 or centers.shape[1] != 2:
        raise ScoringInputError(f"cluster centres must be [C, 2] metres, got shape {centers.shape}")
    if not (len(pos) == len(neg) == len(centers)):
        raise ScoringInputError(
            f"{len(centers)} cluster centres but {len(pos)} pos and {len(neg)} neg scores")
    return centers, pos, neg


def _stack_frontiers(frontier_cells: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All frontier cells [M, 2] and the index of the frontier each belongs to [M]."""
    arrays = []
    for i, cells in enumerate(frontier_cells):
        cells = np.asarray(cells)
        if cells.size == 0:
            cells = cells.reshape(0, 2)
        if cells.ndim != 2 or cells.shape[1] != 2 or not np.issubdtype(cells.dtype, np.integer):
            raise ScoringInputError(f"frontier {i} must be int cells [N, 2], got {cells.dtype} {cells.shape}")
        arrays.append(cells.astype(np.int64, copy=False))
    sizes = np.array([len(a) for a in arrays], dtype=np.int64)
    return np.concatenate(arrays, axis=0), np.repeat(np.arange(len(arrays)), sizes)
