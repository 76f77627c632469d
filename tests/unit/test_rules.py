"""The planner rules of services/planner/scoring.py: the paper's bonus in metres, and the robust rule's
bounded preference, whose properties are pinned here."""

from __future__ import annotations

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


@pytest.mark.parametrize("seed", range(20))
def test_scores_that_do_not_tell_clusters_apart_leave_the_nearest_frontier_chosen(seed):
    rng = np.random.default_rng(seed)
    dist, cluster_dist = _frontiers(rng, 12)
    if not np.isfinite(dist).any():
        dist[0] = 3.0
    pos, neg = np.full(12, rng.random()), np.full(12, rng.random())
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
    assert dist[chosen] <= np.min(dist) + ROBUST.robust_detour_m
    assert np.all(h[np.isinf(dist)] == -np.inf)


def test_a_better_scored_frontier_wins_within_the_budget_and_the_preference_is_bounded():
    dist = np.array([4.0, 6.0, 20.0])
    cluster_dist = np.zeros(3)
    pos, neg = np.array([0.0, 1.0, 1.0]), np.array([1.0, 0.0, 0.0])
    h = robust_frontier_scores(dist, pos, neg, cluster_dist, ROBUST)
    assert int(np.argmax(h)) == 1  # 6 m with the best score beats 4 m with the worst
    assert h[2] == -np.inf  # 20 m is past the 5 m budget whatever its score
    far = robust_frontier_scores(np.array([4.0, 9.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]),
                                 np.zeros(2), ScoringParams(rule="robust", robust_detour_m=50.0))
    # at gain 0.5 the best looks at most half as far and the worst 1.5 times: 9 * 0.75 > 4 * 1.25
    assert int(np.argmax(far)) == 0


def test_a_cluster_beyond_delta_gives_its_frontier_no_preference():
    dist = np.array([4.0, 5.0])
    h = robust_frontier_scores(dist, np.array([0.0, 1.0]), np.array([0.0, 0.0]), np.array([0.0, 3.0]), ROBUST)
    assert int(np.argmax(h)) == 0


def test_a_method_runs_under_the_rule_its_name_or_the_command_gives():
    from lab.eval.jobs import EvalError, parse_methods

    named, = parse_methods("random@6m+robust")
    assert (named.name, named.cluster_threshold_m, named.rule) == ("random", 6.0, "robust")
    assert named.env()["LFG_PLANNER_RULE"] == "robust"
    fbe, random, oracle = parse_methods("fbe,random,oracle+paper", rule="robust")
    assert (fbe.label, fbe.rule) == ("fbe", None)  # FBE uses no scores: the same under every rule
    assert (random.label, random.rule) == ("random+robust", "robust")
    assert (oracle.label, oracle.rule) == ("oracle+paper", "paper")
    assert [m.label for m in parse_methods("random", rule="paper")] == ["random"]  # the default is not named
    with pytest.raises(EvalError, match="no planner rule 'wild'"):
        parse_methods("random+wild")
