"""The statistics of the eval reports (lab/eval/stats.py): means with intervals, score AUC, paired gains
over a baseline and the house bootstrap."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import stats

from lab.eval.results import EvalReportError
from lab.eval.stats import (
    Interval,
    house_bootstrap,
    mean_interval,
    paired_differences,
    paired_proportion_difference,
    ranking_auc,
    score_auc,
)
from lab.eval.summary import summarise
from lab.eval.tables import markdown_summary
from tests.unit.eval_rows import line_of, make_row

# --------------------------------------------------------------------------------------------- intervals


def test_wilson_interval_of_8_in_10():
    interval = mean_interval([True] * 8 + [False] * 2, binary=True)
    assert interval.mean == pytest.approx(0.8)
    assert interval.low == pytest.approx(0.490, abs=1e-3)
    assert interval.high == pytest.approx(0.943, abs=1e-3)


def test_wilson_interval_stays_inside_unit_range_at_the_extremes():
    all_failures = mean_interval([0] * 12, binary=True)
    all_successes = mean_interval([1] * 12, binary=True)
    assert all_failures.low == 0.0 and 0.0 < all_failures.high < 0.3
    assert all_successes.high == 1.0 and 0.7 < all_successes.low < 1.0


def test_binary_interval_rejects_non_binary_values():
    with pytest.raises(ValueError) as error:
        mean_interval([0.0, 0.5, 1.0], binary=True)
    assert error.value.reason == "not_binary"


def test_t_interval_matches_scipy():
    sample = [3.2, 1.1, 4.8, 2.5, 0.4, 6.1, 2.2]
    expected = stats.t.interval(0.95, len(sample) - 1, loc=np.mean(sample), scale=stats.sem(sample))
    interval = mean_interval(sample)
    assert interval.mean == pytest.approx(np.mean(sample))
    assert (interval.low, interval.high) == pytest.approx(expected)


def test_t_interval_is_clipped_to_unit_range_only_for_unit_values():
    spl_like = [0.0, 0.0, 0.9, 0.95, 0.0]
    unclipped = stats.t.interval(0.95, 4, loc=np.mean(spl_like), scale=stats.sem(spl_like))
    assert unclipped[0] < 0  # the check below would be vacuous otherwise
    clipped = mean_interval(spl_like)
    assert clipped.low == 0.0
    assert clipped.high == pytest.approx(unclipped[1])
    assert mean_interval(spl_like, clip_to_unit=False).low == pytest.approx(unclipped[0])


def test_a_single_value_has_a_degenerate_t_interval_but_a_real_wilson_one():
    assert mean_interval([0.42]) == Interval(0.42, 0.42, 0.42)
    one_failure = mean_interval([False], binary=True)  # Wilson: one episode says little
    assert one_failure.mean == 0.0 and one_failure.low == 0.0 and 0.75 < one_failure.high < 0.8


def test_empty_values_raise():
    with pytest.raises(ValueError) as error:
        mean_interval([])
    assert error.value.reason == "empty"
    with pytest.raises(ValueError):
        mean_interval([], binary=True)


def test_non_finite_values_raise():
    with pytest.raises(EvalReportError) as error:
        mean_interval([1.0, math.nan])
    assert error.value.reason == "not_finite"


# --------------------------------------------------------------------------------------------- score AUC


@pytest.mark.parametrize(("truth", "score", "expected"), [
    ([1, 0, 0], [0.9, 0.1, 0.2], 1.0),
    ([1, 0, 0], [0.1, 0.9, 0.2], 0.0),
    ([1, 1, 0, 0], [0.5, 0.5, 0.5, 0.5], 0.5),   # ties count half: scores that say nothing
    ([1, 0, 1, 0], [0.8, 0.6, 0.4, 0.2], 0.75),  # 3 of the 4 relevant-irrelevant pairs in order
    ([0, 0], [0.1, 0.2], None),                  # nothing relevant: undefined
])
def test_ranking_auc(truth, score, expected):
    assert ranking_auc(truth, score) == (pytest.approx(expected) if expected is not None else None)


def test_score_auc_pools_the_audited_clusters_and_ranks_them_as_the_planner_does():
    # [truth, pos, neg]; pos - neg ranks the relevant third cluster (0.3 - 0.0) above the second (0.5 - 0.3), which
    # would make every pair right, but the planner's 300 pos - 150 neg puts the second first (105 > 90): 3 of 4 pairs
    rows = [make_row("lfg", "h", 0, True, score_audit=[[1, 0.9, 0.0], [0, 0.5, 0.3], [1, 0.3, 0.0]]),
            make_row("lfg", "h", 1, True, score_audit=[[0, 0.1, 0.9]]),
            make_row("lfg", "h", 2, True, score_audit=[]),  # nothing scored in that episode
            make_row("lfg", "h", 3, True)]  # older rows have no audit
    figures = score_auc(rows)
    assert figures["audited_clusters"] == 4
    assert figures["score_auc"]["mean"] == pytest.approx(0.75)
    assert 0.0 <= figures["score_auc"]["low"] <= figures["score_auc"]["high"] <= 1.0
    # within episode 0 (the only one with both kinds) the ranking gets 1 of its 2 pairs right
    assert figures["score_auc_within"]["mean"] == pytest.approx(0.5)
    assert score_auc([make_row("fbe", "h", 0, True, score_audit=None)]) == {
        "score_auc": None, "score_auc_within": None, "audited_clusters": 0}
    summary = summarise(rows + [make_row("fbe", "h", 0, True, score_audit=None)])
    markdown = markdown_summary(summary, title="t")
    assert re.search(r"\| 0\.75 \[\d\.\d\d, \d\.\d\d\] \|", line_of(markdown, "Methods", "lfg"))
    assert summary["fbe"]["score_auc"] is None


def test_score_auc_within_episodes_ignores_pairs_the_planner_never_compares():
    # each episode ranks its own clusters perfectly, but one scores everything high and the other low, so
    # pooled pairs across the two episodes come out wrong: pooled 5 of 9 pairs right, within 4 of 4
    rows = [make_row("lfg", "a", 0, True, score_audit=[[1, 0.9, 0.0], [0, 0.8, 0.0], [0, 0.85, 0.0]]),
            make_row("lfg", "b", 0, True, score_audit=[[1, 0.2, 0.0], [1, 0.25, 0.0], [0, 0.1, 0.0]])]
    figures = score_auc(rows)
    assert figures["score_auc"]["mean"] == pytest.approx(5 / 9)
    assert figures["score_auc_within"] == {"mean": 1.0, "low": 1.0, "high": 1.0}
    markdown = markdown_summary(summarise(rows), title="t")
    assert "| 0.56 [" in line_of(markdown, "Methods", "lfg") and "| 1.00 [1.00, 1.00] |" in line_of(
        markdown, "Methods", "lfg")
    # every pair weighs the same: 1 pair right in one episode and 4 wrong in another give 1/5, not the
    # episodes' mean of 1/2
    rows = [make_row("lfg", "a", 0, True, score_audit=[[1, 0.9, 0.0], [0, 0.1, 0.0]]),
            make_row("lfg", "b", 0, True, score_audit=[[1, 0.1, 0.0], [1, 0.2, 0.0], [0, 0.5, 0.0], [0, 0.6, 0.0]])]
    assert score_auc(rows)["score_auc_within"]["mean"] == pytest.approx(0.2)


def test_score_auc_interval_comes_from_resampling_houses_and_is_repeatable():
    rng = np.random.default_rng(3)
    rows = []
    for episode in range(30):  # scores that know a little: relevant clusters get a higher pos on average
        truth = rng.integers(0, 2, 5)
        rows.append(make_row("lfg", f"h{episode % 10}", episode, True,
                             score_audit=[[float(t), float(np.clip(0.3 * t + rng.random() * 0.7, 0, 1)), 0.0]
                                          for t in truth]))
    first, again = score_auc(rows), score_auc(rows)
    assert first == again
    auc = first["score_auc"]
    assert 0.5 < auc["mean"] < 1.0 and auc["low"] < auc["mean"] < auc["high"]
    # a house's episodes repeat its clusters and their scores: more of them must not narrow the interval
    repeated = rows + [dict(r, episode_id=f"{r['episode_id']}-again") for r in rows]
    assert score_auc(repeated)["score_auc"] == pytest.approx(auc)
    within = first["score_auc_within"]
    assert within["low"] < within["mean"] < within["high"]
    assert score_auc(repeated)["score_auc_within"] == pytest.approx(within)


# ------------------------------------------------------------------------------------ paired differences


def test_paired_differences_strip_run_tokens_and_report_the_gain():
    baseline_success = [True, False, False, True, False, True, False, False, True, False]
    rows = [make_row("fbe", "h", i, s, token="~abc123") for i, s in enumerate(baseline_success)]
    # lfg wins exactly one more episode (episode 1); everything else ties
    rows += [make_row("lfg", "h", i, s or i == 1, token="~def456") for i, s in enumerate(baseline_success)]
    paired = paired_differences(rows)
    assert set(paired) == {"lfg"}
    assert paired["lfg"].mean == pytest.approx(0.1)
    assert paired["lfg"] == paired_proportion_difference([float(s or i == 1) for i, s in enumerate(baseline_success)],
                                                         [float(s) for s in baseline_success])
    assert paired["lfg"].low < 0 < paired["lfg"].high  # one win in ten is no evidence; not clipped at 0


def test_paired_differences_always_better_excludes_zero():
    rows = [make_row("fbe", "h", i, i % 2 == 0, token="~aa") for i in range(8)]
    rows += [make_row("greedy", "h", i, True, token="~bb") for i in range(8)]
    interval = paired_differences(rows)["greedy"]
    assert interval.mean == pytest.approx(0.5)
    assert 0 < interval.low < 0.5 < interval.high <= 1.0


def test_paired_proportion_interval_covers_the_true_difference_95_percent_of_the_time():
    # small paired samples with correlated outcomes, as two planners on the same episodes give
    rng = np.random.default_rng(7)
    cells = np.array([0.45, 0.25, 0.10, 0.20])  # both succeed, only ours, only theirs, neither
    true_difference = cells[1] - cells[2]
    covered = 0
    trials = 2000
    for _ in range(trials):
        kinds = rng.choice(4, size=30, p=cells)
        ours = [1.0 if k in (0, 1) else 0.0 for k in kinds]
        theirs = [1.0 if k in (0, 2) else 0.0 for k in kinds]
        interval = paired_proportion_difference(ours, theirs)
        covered += interval.low <= true_difference <= interval.high
    assert 0.93 <= covered / trials <= 0.99


def test_paired_proportion_interval_is_not_a_point_when_every_pair_agrees():
    # two episodes, both lost by ours and won by theirs: a t interval on the differences would be [-1, -1]
    interval = paired_proportion_difference([0.0, 0.0], [1.0, 1.0])
    assert interval.mean == -1.0 and interval.low == -1.0
    assert -1.0 < interval.high < 0.0
    ties = paired_proportion_difference([1.0] * 5, [1.0] * 5)
    assert ties.mean == 0.0 and ties.low < 0.0 < ties.high


def test_paired_proportion_interval_narrows_towards_the_normal_one_with_many_episodes():
    rng = np.random.default_rng(3)
    theirs = (rng.random(4000) < 0.6).astype(float)
    ours = np.where(rng.random(4000) < 0.8, theirs, 1.0 - theirs)  # correlated, as paired runs are
    interval = paired_proportion_difference(list(ours), list(theirs))
    differences = ours - theirs
    wald = stats.t.interval(0.95, len(differences) - 1, loc=differences.mean(), scale=stats.sem(differences))
    assert (interval.low, interval.high) == pytest.approx(wald, abs=0.003)


def test_paired_proportion_interval_refuses_unpaired_input():
    with pytest.raises(EvalReportError, match="unpaired"):
        paired_proportion_difference([1.0, 0.0], [1.0])
    with pytest.raises(EvalReportError, match="unpaired"):
        paired_proportion_difference([], [])


def test_paired_differences_match_on_house_episode_and_seed():
    rows = [make_row("fbe", "h1", 0, False, seed=0), make_row("fbe", "h1", 1, False, seed=0),
            make_row("fbe", "h2", 0, False, seed=0)]
    # same ids without any run token; only h1-0 and h1-1 at seed 0 match
    rows += [make_row("lfg", "h1", 0, True, seed=0, token="~0f0f"), make_row("lfg", "h1", 1, False, seed=0),
             make_row("lfg", "h2", 0, True, seed=1)]
    interval = paired_differences(rows)["lfg"]
    assert interval.mean == pytest.approx(0.5)


def test_paired_differences_leave_out_methods_with_too_few_matches():
    rows = [make_row("fbe", "h", i, False, token="~01") for i in range(5)]
    rows += [make_row("lfg", "h", i, True, token="~02") for i in range(5)]
    rows += [make_row("no-cot", "h", 0, True, token="~03")]  # one shared episode only
    rows += [make_row("ask", "other-house", i, True) for i in range(5)]  # none shared
    assert set(paired_differences(rows)) == {"lfg"}
    assert paired_differences(rows, baseline="missing") == {}


def test_paired_differences_on_another_metric():
    rows = [make_row("fbe", "h", i, False, spl=0.2) for i in range(3)]
    rows += [make_row("lfg", "h", i, False, spl=s) for i, s in enumerate([0.3, 0.4, 0.5])]
    interval = paired_differences(rows, metric="spl")["lfg"]
    assert interval.mean == pytest.approx(0.2)


def test_gains_that_come_from_a_few_houses_are_not_taken_for_a_general_gain():
    # 10 houses of 4 episodes: FBE fails all 40, the method wins every episode of houses 0 and 1 alone
    rows = [make_row("fbe", f"h{h}", i, False) for h in range(10) for i in range(4)]
    rows += [make_row("lfg", f"h{h}", i, h < 2) for h in range(10) for i in range(4)]
    episode_level = paired_proportion_difference([float(h < 2) for h in range(10) for _ in range(4)], [0.0] * 40)
    assert episode_level.low > 0  # 8 wins, no loss in 40 episodes, taken as independent
    interval = paired_differences(rows)["lfg"]
    assert interval.mean == pytest.approx(0.2)
    assert interval.low <= 0 < interval.high  # 8 of 10 houses gain nothing: a draw without houses 0 and 1 is common
    assert interval.high >= episode_level.high
    # the same 8 wins spread over 40 houses of one episode each: nothing to widen for
    spread = [make_row("fbe", f"h{i}", 0, False) for i in range(40)]
    spread += [make_row("lfg", f"h{i}", 0, i < 8) for i in range(40)]
    assert paired_differences(spread)["lfg"] == episode_level


def test_the_house_bootstrap_keeps_its_coverage_where_episodes_of_a_house_are_alike():
    # SPL gains with a house effect as large as the episode noise: 25 houses of 4 episodes, as on Gibson
    rng = np.random.default_rng(11)
    true_gain, trials, covered, covered_by_t = 0.05, 300, 0, 0
    for trial in range(trials):
        house_effect = rng.normal(0.0, 0.1, 25)
        rows = []
        for h in range(25):
            for i in range(4):
                rows.append(make_row("fbe", f"h{h}", i, False, spl=0.0))
                rows.append(make_row("lfg", f"h{h}", i, False, spl=true_gain + house_effect[h] + rng.normal(0.0, 0.1)))
        interval = paired_differences(rows, metric="spl", resamples=500, seed=trial)["lfg"]
        covered += interval.low <= true_gain <= interval.high
        gains = [r["spl"] for r in rows if r["method"] == "lfg"]
        t = mean_interval(gains, clip_to_unit=False)
        covered_by_t += t.low <= true_gain <= t.high
    assert covered / trials >= 0.90  # about 0.93 over 2000 trials (a bootstrap of 25 houses is a little short)
    assert covered_by_t / trials <= 0.86  # about 0.79: what the episode-level interval alone would have claimed


def test_house_bootstrap_refuses_empty_houses():
    with pytest.raises(EvalReportError, match="empty"):
        house_bootstrap([[0.1], []])
    assert house_bootstrap([[0.2, 0.2], [0.2]]) == (pytest.approx(0.2), pytest.approx(0.2))
