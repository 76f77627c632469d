"""h(f) and the frontier choice (services/planner/scoring.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.pathing import DistanceField, traversable_mask
from services.planner.scoring import (
    ScoringInputError,
    ScoringParams,
    choose_frontier,
    choose_frontier_toward_cluster,
    frontier_score,
    frontier_scores,
    turns_back,
)
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D

CELL_M = 0.05
NO_CLUSTERS = (np.empty((0, 2)), np.empty(0), np.empty(0))


def open_field(rows: int = 200, cols: int = 200, agent: tuple[int, int] = (100, 100),
               walls: list[tuple[slice, slice]] = ()) -> tuple[DistanceField, GridSpec]:
    occupancy = np.full((rows, cols), FREE, dtype=np.uint8)
    for wall in walls:
        occupancy[wall] = OCCUPIED
    spec = GridSpec(0.0, 0.0, CELL_M, rows, cols)
    x, y = spec.cell_to_world(*agent)
    return DistanceField(traversable_mask(occupancy), spec, Pose2D(float(x), float(y), 0.0)), spec


def column_frontier(col: int, rows: range = range(95, 106)) -> np.ndarray:
    """A vertical frontier segment at col (rows 95..105 by default), as mapping sends it."""
    return np.array([[r, col] for r in rows], dtype=np.int32)


def cell_xy(spec: GridSpec, row: int, col: int) -> list[float]:
    x, y = spec.cell_to_world(row, col)
    return [float(x), float(y)]


def test_frontier_score_adds_language_scores_only_within_delta():
    assert frontier_score(3.0, pos=0.5, neg=0.2, cluster_dist_m=1.0) == pytest.approx(300 * 0.5 - 150 * 0.2 - 3.0)
    assert frontier_score(3.0, pos=0.5, neg=0.2, cluster_dist_m=2.0) == -3.0
    assert frontier_score(3.0, pos=1.0, neg=0.0, cluster_dist_m=0.5, w_pos=10.0, delta_m=0.4) == -3.0


def test_vectorised_scores_match_the_scalar_rule_with_unscored_clusters_as_zero():
    rng = np.random.default_rng(7)
    dist = rng.uniform(0.0, 10.0, 50)
    pos = rng.uniform(0.0, 1.0, 50)
    neg = rng.uniform(0.0, 1.0, 50)
    pos[::5] = np.nan
    neg[::5] = np.nan
    cluster_dist = rng.uniform(0.0, 4.0, 50)
    expected = [frontier_score(d, 0.0 if math.isnan(p) else p, 0.0 if math.isnan(n) else n, c)
                for d, p, n, c in zip(dist, pos, neg, cluster_dist)]
    np.testing.assert_allclose(frontier_scores(dist, pos, neg, cluster_dist, ScoringParams()), expected)


def test_nearest_frontier_is_chosen_without_clusters():
    field, spec = open_field()
    frontiers = [column_frontier(160), column_frontier(130), column_frontier(180)]
    choice = choose_frontier(frontiers, field, spec, *NO_CLUSTERS)
    assert choice.index == 1
    assert choice.target_cell == (100, 130)
    assert choice.dist_m == pytest.approx(30 * CELL_M)
    np.testing.assert_allclose(choice.h, -choice.frontier_dist_m)


def test_nearest_frontier_is_chosen_when_clusters_are_unscored():
    field, spec = open_field()
    frontiers = [column_frontier(160), column_frontier(130)]
    centers = np.array([cell_xy(spec, 100, 165), cell_xy(spec, 100, 135)])
    choice = choose_frontier(frontiers, field, spec, centers, np.full(2, np.nan), np.full(2, np.nan))
    assert choice.index == 1
    assert choice.cluster_index == 1
    np.testing.assert_allclose(choice.h, [-60 * CELL_M, -30 * CELL_M])


def test_frontier_near_a_positive_cluster_wins_over_a_nearer_one():
    field, spec = open_field()
    frontiers = [column_frontier(130), column_frontier(180)]
    centers = np.array([cell_xy(spec, 100, 185)])
    choice = choose_frontier(frontiers, field, spec, centers, np.array([1.0]), np.array([0.0]))
    assert choice.index == 1
    assert choice.cluster_index == 0
    assert choice.h[1] == pytest.approx(300.0 - 80 * CELL_M)


def test_negative_score_pushes_a_frontier_down():
    field, spec = open_field()
    frontiers = [column_frontier(130), column_frontier(160)]
    centers = np.array([cell_xy(spec, 100, 132), cell_xy(spec, 100, 170)])
    choice = choose_frontier(frontiers, field, spec, centers, np.array([0.0, 0.0]), np.array([1.0, 0.0]))
    assert choice.index == 1
    assert choice.h[0] == pytest.approx(-150.0 - 30 * CELL_M)


def test_cluster_farther_than_delta_has_no_influence():
    field, spec = open_field()
    frontiers = [column_frontier(130), column_frontier(160)]
    centers = np.array([cell_xy(spec, 100, 160 + 41)])  # 2.05 m from the far frontier's target
    choice = choose_frontier(frontiers, field, spec, centers, np.array([1.0]), np.array([0.0]))
    assert choice.index == 0
    assert choice.cluster_index == -1
    assert choice.h[1] == pytest.approx(-60 * CELL_M)


def test_only_the_nearest_cluster_counts_for_a_frontier():
    field, spec = open_field()
    frontiers = [column_frontier(130), column_frontier(160)]
    # The far frontier has an unscored cluster 0.25 m away and a positive one 1 m away.
    centers = np.array([cell_xy(spec, 100, 165), cell_xy(spec, 100, 180)])
    choice = choose_frontier(frontiers, field, spec, centers, np.array([np.nan, 1.0]), np.array([np.nan, 0.0]))
    assert choice.index == 0
    assert choice.h[1] == pytest.approx(-60 * CELL_M)


def test_unreachable_frontier_is_skipped_even_next_to_a_positive_cluster():
    box = [(slice(20, 61), slice(140, 141)), (slice(20, 61), slice(180, 181)),
           (slice(20, 21), slice(140, 181)), (slice(60, 61), slice(140, 181))]
    field, spec = open_field(walls=box)
    inside_box = column_frontier(160, rows=range(35, 46))
    frontiers = [inside_box, column_frontier(60)]
    centers = np.array([cell_xy(spec, 40, 160)])
    choice = choose_frontier(frontiers, field, spec, centers, np.array([1.0]), np.array([0.0]))
    assert choice.index == 1
    assert choice.h[0] == -np.inf
    assert np.isinf(choice.frontier_dist_m[0])
    assert tuple(choice.target_cells[0]) == (-1, -1)


def test_no_frontier_gives_no_choice():
    field, spec = open_field()
    assert choose_frontier([], field, spec, *NO_CLUSTERS) is None
    assert choose_frontier([np.empty((0, 2), dtype=np.int32)], field, spec, *NO_CLUSTERS) is None


def test_only_unreachable_frontiers_give_no_choice():
    field, spec = open_field(walls=[(slice(None), slice(150, 152))])
    assert choose_frontier([column_frontier(170)], field, spec, *NO_CLUSTERS) is None


def test_frontier_target_is_its_cell_nearest_the_agent():
    field, spec = open_field()
    diagonal = np.array([[100 + k, 140 + k] for k in range(-10, 11)], dtype=np.int32)
    choice = choose_frontier([diagonal], field, spec, *NO_CLUSTERS)
    assert choice.target_cell == (90, 130)  # octile 34.1 cells; the segment's middle is 40
    expected_m = min(field.distance_at(diagonal[:, 0], diagonal[:, 1]))
    assert choice.dist_m == pytest.approx(expected_m)
    assert float(field.distance_at(*choice.target_cell)) == pytest.approx(expected_m)


def test_equal_scores_go_to_the_lower_frontier_index():
    field, spec = open_field()
    east, west = column_frontier(130), column_frontier(70)
    assert choose_frontier([east, west], field, spec, *NO_CLUSTERS).index == 0
    assert choose_frontier([west, east], field, spec, *NO_CLUSTERS).index == 0


def test_mismatched_cluster_arrays_are_rejected():
    field, spec = open_field()
    with pytest.raises(ScoringInputError):
        choose_frontier([column_frontier(130)], field, spec, np.zeros((2, 2)), np.zeros(3), np.zeros(2))
    with pytest.raises(ScoringInputError):
        choose_frontier([np.zeros((4, 3), dtype=np.int32)], field, spec, *NO_CLUSTERS)


def test_greedy_heads_for_the_frontier_nearest_the_named_cluster_even_when_it_is_far():
    field, spec = open_field()
    near, far = column_frontier(110), column_frontier(190)  # 0.5 m and 4.5 m from the agent
    centers = np.array([cell_xy(spec, 100, 112), cell_xy(spec, 100, 195)])
    choice = choose_frontier_toward_cluster([near, far], field, spec, centers, np.array([0.2, 0.7]))
    assert choice.index == 1 and choice.cluster_index == 1
    # without a named cluster the near frontier wins
    assert choose_frontier([near, far], field, spec, *NO_CLUSTERS).index == 0


def test_greedy_without_a_named_cluster_is_plain_frontier_exploration():
    field, spec = open_field()
    near, far = column_frontier(110), column_frontier(190)
    centers = np.array([cell_xy(spec, 100, 195)])
    for pos in (np.array([np.nan]), np.array([0.0])):
        choice = choose_frontier_toward_cluster([near, far], field, spec, centers, pos)
        assert choice.index == 0 and choice.cluster_index == -1


@pytest.mark.parametrize("old, new, expected", [
    ((3.0, 0.0), (-2.0, 0.0), True),   # gave up the target ahead for one behind
    ((3.0, 0.0), (0.5, 3.0), False),   # beside, not behind: the dot product is positive
    ((3.0, 0.0), (5.0, 1.0), False),   # further on the same side
    ((0.3, 0.0), (-2.0, 0.0), False),  # the old target was reached (within 0.5 m): moving on is not a turn-back
])
def test_turns_back_only_for_an_unreached_target_given_up_for_one_behind_the_robot(old, new, expected):
    assert turns_back(0.0, 0.0, old, new, reached_m=0.5) is expected


def test_a_target_that_shifts_less_than_a_metre_is_the_same_place():
    # the frontier's nearest cell can slide past the robot's side as it moves: not a change of mind
    assert not turns_back(0.0, 0.0, (0.6, 0.0), (-0.3, 0.0), reached_m=0.5)
    assert turns_back(0.0, 0.0, (0.6, 0.0), (-0.5, 0.0), reached_m=0.5)
