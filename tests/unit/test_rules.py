"""The planner rules of services/planner/scoring.py: the paper's bonus in metres, and the robust rule's
bounded bonus that the search's evidence takes away, whose properties are pinned here."""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest

from services.planner.scoring import RULES, ScoringParams, robust_frontier_scores
from shared.config import PlannerRule, PlannerSettings

ROBUST = ScoringParams(rule="robust")


def _frontiers(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Distances to n frontiers (a few unreachable) and each one's distance to its nearest cluster."""
    dist = rng.uniform(0.5, 30.0, n)
    dist[rng.random(n) < 0.2] = np.inf
    return dist, rng.uniform(0.0, 4.0, n)


def test_the_settings_offer_exactly_the_rules_of_the_table():
    assert set(typing.get_args(PlannerRule)) == set(RULES)
    assert PlannerSettings().rule == "paper"
    # the planner runs on the settings; the pure core's defaults must say the same
    assert PlannerSettings().robust_bonus_m == ScoringParams().robust_bonus_m


@pytest.mark.parametrize("seed", range(20))
def test_scores_that_do_not_tell_clusters_apart_leave_the_nearest_frontier_chosen(seed):
    rng = np.random.default_rng(seed)
    dist, cluster_dist = _frontiers(rng, 12)
    if not np.isfinite(dist).any():
        dist[0] = 3.0
    # the same pos for every cluster, and a neg that rules nothing out (what it rules out is pinned below)
    pos = np.full(12, rng.random())
    neg = rng.random() * pos
    h = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST)
    assert int(np.argmax(h)) == int(np.argmax(-dist))
    unscored = robust_frontier_scores(dist, np.full(12, np.nan), np.full(12, np.nan), cluster_dist, ROBUST)
    assert int(np.argmax(unscored)) == int(np.argmax(-dist))


@pytest.mark.parametrize("seed", range(20))
def test_no_score_makes_an_unreachable_frontier_or_a_detour_past_the_budget_win(seed):
    rng = np.random.default_rng(100 + seed)
    dist, cluster_dist = _frontiers(rng, 15)
    dist[0] = rng.uniform(0.5, 30.0)  # at least one reachable
    pos, neg = rng.random(15), rng.random(15)
    pos[np.isinf(dist)] = 1.0  # the best scores sit behind walls
    neg[np.isinf(dist)] = 0.0
    h = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST)
    chosen = int(np.argmax(h))
    assert np.isfinite(dist[chosen])
    bound = ROBUST.robust_bonus_m * (1.0 + ROBUST.w_neg / ROBUST.w_pos)
    assert dist[chosen] <= np.min(dist) + bound
    assert np.all(h[np.isinf(dist)] == -np.inf)
    halved = dataclasses.replace(ROBUST, trust=0.5)
    chosen = int(np.argmax(robust_frontier_scores(dist, pos, neg, cluster_dist, halved)))
    assert dist[chosen] <= np.min(dist) + 0.5 * bound


def test_a_better_scored_frontier_wins_within_the_bonus_and_no_farther():
    dist = np.array([4.0, 9.0, 20.0])  # at 10 m of bonus, ruling out costs the nearest 5 m
    cluster_dist = np.zeros(3)
    pos, neg = np.array([0.0, 1.0, 1.0]), np.array([1.0, 0.0, 0.0])
    h = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST)
    assert int(np.argmax(h)) == 1  # 9 m with the best score beats 4 m with the worst: 10 m of bonus
    assert h[2] < h[0]  # 16 m past the nearest is more than 10 + 5 m
    # with no trust left the scores change nothing
    untrusted = dataclasses.replace(ROBUST, trust=0.0)
    assert int(np.argmax(robust_frontier_scores(dist, pos, neg, cluster_dist, untrusted))) == 0


def test_a_frontier_is_valued_against_every_scored_cluster_not_only_those_beside_frontiers():
    # one frontier beside a cluster: its value is measured on the range of all the clusters the model scored
    dist, cluster_dist = np.array([4.0, 9.0]), np.array([5.0, 0.5])
    pos, neg = np.array([np.nan, 1.0]), np.array([np.nan, 0.0])
    alone = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST)
    assert int(np.argmax(alone)) == 0  # no range among the frontiers' own clusters: no bonus
    h = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST, cluster_pos=np.array([0.0, 1.0, 0.2]))
    assert int(np.argmax(h)) == 1


def test_each_drawing_cluster_seen_all_around_without_the_goal_halves_the_trust():
    from services.planner.memory import SearchMemory, note_drawing_cluster, note_language_evidence
    from services.planner.scoring import FrontierChoice

    def choice(index: int, cluster: int) -> FrontierChoice:
        dist = np.array([2.0, 6.0])
        return FrontierChoice(index=index, target_cell=(0, 0), dist_m=float(dist[index]), cluster_index=cluster,
                              h=np.zeros(2), frontier_dist_m=dist, target_cells=np.zeros((2, 2), dtype=np.int64))

    centers = np.array([[5.0, 0.0], [0.0, 5.0]])
    memory = SearchMemory()
    note_drawing_cluster(memory, choice(0, 0), centers)  # the nearest frontier: the scores changed nothing
    note_drawing_cluster(memory, choice(1, 0), centers)
    note_drawing_cluster(memory, choice(1, 0), centers + 0.1)  # the same cluster, its centre moved a little
    note_drawing_cluster(memory, choice(1, 1), centers)
    assert memory.drawing_clusters == [(5.0, 0.0), (0.0, 5.0)]
    note_language_evidence(memory, np.array([[6.0, 1.0], [1.0, 6.0]]), reach_m=2.0)  # both still open
    assert memory.language_misses == 0 and memory.language_trust(0.5) == 1.0
    note_language_evidence(memory, np.array([[1.0, 6.0]]), reach_m=2.0)  # the first is seen all around
    assert memory.language_misses == 1 and memory.language_trust(0.5) == 0.5
    memory.goal_points = np.array([[0.0, 6.0]])  # the goal is in the map: no more misses
    note_language_evidence(memory, np.empty((0, 2)), reach_m=2.0)
    assert memory.language_misses == 1 and memory.drawing_clusters == [(0.0, 5.0)]


def test_what_the_scores_rule_out_pushes_the_robot_away_and_a_tie_of_pos_over_neg_does_not():
    dist, cluster_dist = np.array([4.0, 6.0]), np.array([0.5, 5.0])  # the nearest frontier lies by a cluster
    ruled_out = robust_frontier_scores(dist, np.array([0.0, np.nan]), np.array([1.0, np.nan]), cluster_dist, ROBUST)
    assert int(np.argmax(ruled_out)) == 1
    even = robust_frontier_scores(dist, np.array([0.5, np.nan]), np.array([0.5, np.nan]), cluster_dist, ROBUST)
    assert int(np.argmax(even)) == 0


def test_a_warmup_lets_the_trust_grow_with_the_path_and_leaves_it_whole_without_one():
    from services.planner.memory import SearchMemory
    from shared.geometry import Pose2D

    memory = SearchMemory()
    for x in (0.0, 3.0, 3.0, 7.0):  # 7 m along x, one step on the spot
        memory.note_pose(Pose2D(x_m=x, y_m=0.0, yaw_rad=0.0))
    assert memory.travelled_m == pytest.approx(7.0)
    assert memory.language_trust(0.5) == 1.0
    assert memory.language_trust(0.5, warmup_m=14.0) == pytest.approx(0.5)
    memory.language_misses = 1
    assert memory.language_trust(0.5, warmup_m=14.0) == pytest.approx(0.25)
    assert memory.language_trust(0.5, warmup_m=5.0) == pytest.approx(0.5)
    # at the start nothing steers: the nearest frontier wins whatever the scores say
    start = dataclasses.replace(ROBUST, trust=SearchMemory().language_trust(0.5, warmup_m=20.0))
    h = robust_frontier_scores(np.array([1.0, 3.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]),
                               np.array([0.5, 0.5]), start)
    assert int(np.argmax(h)) == 0


# ------------------------------------------------------------------------------------------------ consensus

CONSENSUS = ScoringParams(rule="consensus")


def test_polls_agree_as_far_as_pos_and_neg_run_opposite():
    from services.planner.scoring import poll_agreement

    pos = np.array([0.9, 0.1, 0.5, 0.2])
    assert poll_agreement(pos, 1.0 - pos) == pytest.approx(1.0)  # "search here" exactly where not "avoid"
    assert poll_agreement(pos, pos) == 0.0  # the same clusters favoured in both: a bias, not knowledge
    rng = np.random.default_rng(0)
    unrelated = [poll_agreement(rng.random(40), rng.random(40)) for _ in range(200)]
    assert np.mean(unrelated) < 0.15  # polls that know nothing are unrelated
    assert poll_agreement(np.array([0.3]), np.array([0.6])) == 1.0  # nothing to disagree about
    assert poll_agreement(np.array([0.3, 0.3, np.nan]), np.array([0.1, 0.9, 0.5])) == 1.0
    assert poll_agreement(np.array([0.9, 0.1]), np.array([0.1, 0.9])) == 0.0  # two say nothing: always +-1


@pytest.mark.parametrize("seed", range(20))
def test_consensus_follows_agreeing_polls_as_robust_does_and_disagreeing_ones_not_at_all(seed):
    rng = np.random.default_rng(300 + seed)
    dist, cluster_dist = _frontiers(rng, 12)
    dist[0] = rng.uniform(0.5, 30.0)
    pos, neg = rng.random(12), rng.random(12)
    agreeing = RULES["consensus"](dist, pos, neg, cluster_dist, CONSENSUS)
    assert np.array_equal(agreeing, robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST))
    none = RULES["consensus"](dist, pos, neg, cluster_dist, dataclasses.replace(CONSENSUS, agreement=0.0))
    assert int(np.argmax(none)) == int(np.argmax(-dist))  # FBE's choice
    # whatever the agreement, no unreachable frontier and no detour past the robust rule's bound
    some = dataclasses.replace(CONSENSUS, agreement=float(rng.random()))
    chosen = int(np.argmax(RULES["consensus"](dist, pos, neg, cluster_dist, some)))
    assert np.isfinite(dist[chosen])
    assert dist[chosen] <= np.min(dist) + CONSENSUS.robust_bonus_m * (1.0 + CONSENSUS.w_neg / CONSENSUS.w_pos)
