"""The `lfg eval` report (lab/eval/report.py): intervals, loading, summaries, paired gains, tables, files."""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from lab.eval.report import (
    TABLE_END,
    TABLE_START,
    EvalReportError,
    Interval,
    episode_outcomes,
    house_bootstrap,
    load_results,
    markdown_summary,
    mean_interval,
    outcome_spread,
    paired_differences,
    paired_proportion_difference,
    plot_paired,
    plot_summary,
    plot_worlds,
    ranking_auc,
    score_auc,
    summarise,
    worlds_table,
    write_report,
    write_report_rows,
)
from lab.eval.report import _method_labels

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_row(method: str, house: str, episode: int, success: bool, *, seed: int = 0, token: str = "",
             **overrides: object) -> dict:
    row = {"method": method, "house": house, "episode_id": f"{house}-{episode}{token}", "success": success,
           "spl": 0.5 if success else 0.0, "soft_spl": 0.6 if success else 0.2, "dtg_m": 0.3 if success else 4.0,
           "steps": 120, "path_length_m": 9.0, "geodesic_start_m": 6.0, "llm_requests": 0, "llm_tokens": 0,
           "llm_cache_hits": 0, "wall_s": 2.0, "seed": seed, "world": "procedural", "cluster_threshold_m": None}
    row.update(overrides)
    return row


def write_jsonl(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# ------------------------------------------------------------------------------------------- intervals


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


# --------------------------------------------------------------------------------------------- loading


def test_load_results_ignores_a_truncated_last_line_and_blank_lines(tmp_path, caplog):
    rows = [make_row("fbe", "h1", 0, True), make_row("lfg", "h1", 0, False)]
    path = write_jsonl(tmp_path / "results.jsonl",
                       [json.dumps(rows[0]), "", json.dumps(rows[1]), "   ", json.dumps(rows[0])[:40]])
    with caplog.at_level(logging.WARNING, logger="lab.eval.report"):
        loaded = load_results(path)
    assert loaded == rows
    assert any("malformed last line" in record.getMessage() for record in caplog.records)


def test_load_results_raises_on_a_malformed_middle_line(tmp_path):
    good = json.dumps(make_row("fbe", "h1", 0, True))
    path = write_jsonl(tmp_path / "results.jsonl", [good, '{"method": "lfg", ', good])
    with pytest.raises(ValueError, match="line 2") as error:
        load_results(path)
    assert error.value.reason == "malformed_line"


def test_load_results_counts_lines_including_blank_ones(tmp_path):
    good = json.dumps(make_row("fbe", "h1", 0, True))
    path = write_jsonl(tmp_path / "results.jsonl", [good, "", "[1, 2]", good])
    with pytest.raises(ValueError, match="line 3"):
        load_results(path)


# ------------------------------------------------------------------------------------------- summarise


def test_summarise_means_order_and_houses():
    rows = [
        make_row("lfg", "h1", 0, True, llm_requests=4, llm_tokens=400, llm_cache_hits=1, wall_s=3.0),
        make_row("fbe", "h1", 0, False, wall_s=1.0),
        make_row("lfg", "h2", 0, True, llm_requests=6, llm_tokens=600, llm_cache_hits=3, wall_s=5.0),
        make_row("fbe", "h2", 0, True, wall_s=2.0),
        make_row("lfg", "h2", 1, False, llm_requests=2, llm_tokens=200, wall_s=4.0),
        make_row("fbe", "h2", 1, False, wall_s=3.0),
    ]
    del rows[4]["llm_cache_hits"]  # older rows lack it
    summary = summarise(rows)
    assert list(summary) == ["lfg", "fbe"]
    lfg, fbe = summary["lfg"], summary["fbe"]
    assert lfg["episodes"] == 3 and fbe["episodes"] == 3
    assert lfg["houses"] == 2 and fbe["houses"] == 2
    assert lfg["success"]["mean"] == pytest.approx(2 / 3)
    assert fbe["success"]["mean"] == pytest.approx(1 / 3)
    assert lfg["spl"]["mean"] == pytest.approx(1 / 3)
    assert lfg["soft_spl"]["mean"] == pytest.approx((0.6 + 0.6 + 0.2) / 3)
    assert lfg["dtg_m"]["mean"] == pytest.approx((0.3 + 0.3 + 4.0) / 3)
    assert lfg["llm_requests_per_episode"] == pytest.approx(4.0)
    assert lfg["llm_tokens_per_episode"] == pytest.approx(400.0)
    assert lfg["llm_cache_hits_per_episode"] == pytest.approx(4 / 3)
    assert lfg["wall_s_per_episode"] == pytest.approx(4.0)
    assert fbe["llm_requests_per_episode"] == 0.0
    for figure in ("success", "spl", "soft_spl", "dtg_m"):
        assert lfg[figure]["low"] <= lfg[figure]["mean"] <= lfg[figure]["high"]


def test_turn_backs_are_averaged_over_the_episodes_that_count_them():
    rows = [make_row("lfg", "h", 0, True, turn_backs=3), make_row("lfg", "h", 1, True, turn_backs=0),
            make_row("lfg", "h", 2, False), make_row("fbe", "h", 0, True)]  # older rows lack the count
    summary = summarise(rows)
    assert summary["lfg"]["turn_backs_per_episode"] == pytest.approx(1.5)
    assert summary["lfg"]["turn_backs_episodes"] == 2
    assert summary["fbe"]["turn_backs_per_episode"] is None
    markdown = markdown_summary(summary, title="t")
    assert "| 1.5 (2) |" in _line_of(markdown, "Methods", "lfg")  # 2 of its 3 episodes counted
    assert "| — |" in _line_of(markdown, "Methods", "fbe")
    complete = summarise([make_row("fbe", "h", i, True, turn_backs=i) for i in range(3)])
    assert "| 1.0 |" in _line_of(markdown_summary(complete, title="t"), "Methods", "fbe")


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
    assert re.search(r"\| 0\.75 \[\d\.\d\d, \d\.\d\d\] \|", _line_of(markdown, "Methods", "lfg"))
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
    assert "| 0.56 [" in _line_of(markdown, "Methods", "lfg") and "| 1.00 [1.00, 1.00] |" in _line_of(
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


def test_summarise_dtg_interval_is_not_clipped_to_one():
    rows = [make_row("fbe", "h1", i, False, dtg_m=d) for i, d in enumerate([0.1, 0.9, 0.95, 0.2])]
    dtg = summarise(rows)["fbe"]["dtg_m"]
    expected = stats.t.interval(0.95, 3, loc=np.mean([0.1, 0.9, 0.95, 0.2]), scale=stats.sem([0.1, 0.9, 0.95, 0.2]))
    assert dtg["high"] == pytest.approx(expected[1])
    assert dtg["high"] > 1.0
    assert dtg["low"] >= 0.0


def test_summarise_takes_the_sweep_threshold_from_the_rows_or_the_name():
    rows = [make_row("lfg@3m", "h1", 0, True, cluster_threshold_m=3.0),
            make_row("oracle@2m", "h1", 0, True), make_row("fbe", "h1", 0, True)]
    summary = summarise(rows)
    assert summary["lfg@3m"]["cluster_threshold_m"] == 3.0
    assert summary["oracle@2m"]["cluster_threshold_m"] == 2.0
    assert summary["fbe"]["cluster_threshold_m"] is None


def test_summarise_names_a_missing_field():
    row = make_row("fbe", "h1", 0, True)
    del row["spl"]
    with pytest.raises(ValueError, match="spl") as error:
        summarise([row])
    assert error.value.reason == "missing_field"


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


# --------------------------------------------------------------------------------------------- markdown


def _mixed_rows() -> list[dict]:
    rows = []
    for method in ("fbe", "greedy", "lfg", "no-cot", "lfg@3m", "lfg@2m", "my-variant"):
        for i in range(10):
            threshold = {"lfg@3m": 3.0, "lfg@2m": 2.0}.get(method)
            wins = {"fbe": i < 4, "greedy": i < 5, "lfg": i < 9}.get(method, i < 6)
            rows.append(make_row(method, f"h{i % 3}", i, wins, token="~c0ffee", cluster_threshold_m=threshold,
                                 llm_requests=0 if method == "fbe" else 5, llm_tokens=0 if method == "fbe" else 800))
    return rows


def _line_of(markdown: str, section: str, method: str) -> str:
    body = markdown.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    return next(line for line in body.splitlines() if line.startswith(f"| {method} |"))


def test_markdown_summary_tables_paper_figures_and_markers():
    rows = _mixed_rows()
    summary = summarise(rows)
    paired = paired_differences(rows)
    assert paired["lfg"].low > 0 and paired["greedy"].low < 0 < paired["greedy"].high
    markdown = markdown_summary(summary, title="Eval run", paired=paired, world="procedural")
    assert markdown.startswith("# Eval run")
    assert "procedural" in markdown
    assert "Δ success vs FBE" in markdown

    fbe_line = _line_of(markdown, "Methods", "fbe")
    lfg_line = _line_of(markdown, "Methods", "lfg")
    greedy_line = _line_of(markdown, "Methods", "greedy")
    assert "| 10 |" in fbe_line
    assert "61.1 / 34.0" in fbe_line and "68.9 / 36.0" in lfg_line and "54.4 / 26.9" in greedy_line
    assert _percent_text(summary["fbe"]["success"]) in fbe_line
    assert re.search(r"\+50\.0 \[[0-9.]+, [0-9.]+\]\*", lfg_line)
    assert "*" not in greedy_line
    assert "+10.0 [" in greedy_line
    assert "*" not in fbe_line

    no_cot_line = _line_of(markdown, "Ablations", "no-cot")
    assert "62.3" in no_cot_line
    assert "68.9" in _line_of(markdown, "Ablations", "lfg")
    assert _line_of(markdown, "Ablations", "my-variant")  # a method outside table 1 goes with the ablations

    sweep = markdown.split("## Cluster threshold sweep", 1)[1]
    assert sweep.index("| lfg@2m |") < sweep.index("| lfg@3m |")  # sorted by threshold
    assert "| lfg@3m | 3 |" in sweep
    assert "| lfg@3m |" not in markdown.split("## Cluster threshold sweep", 1)[0]


def _percent_text(figure: dict[str, float]) -> str:
    return f"{100 * figure['mean']:.1f} [{100 * figure['low']:.1f}, {100 * figure['high']:.1f}]"


def test_markdown_figures_are_formatted_with_intervals():
    rows = [make_row("fbe", "h", i, i < 8, dtg_m=1.0 + i / 10) for i in range(10)]
    markdown = markdown_summary(summarise(rows), title="t")
    line = _line_of(markdown, "Methods", "fbe")
    assert "80.0 [49.0, 94.3]" in line  # Wilson, in percent
    assert re.search(r"\| 1\.45 \[\d\.\d\d, \d\.\d\d\] \|", line)  # DTG in metres, two decimals


def test_markdown_without_sweep_or_paired_has_neither():
    rows = [make_row(m, "h", i, i < 3) for m in ("fbe", "lfg") for i in range(5)]
    markdown = markdown_summary(summarise(rows), title="t")
    assert "Cluster threshold sweep" not in markdown
    assert "Δ success" not in markdown
    assert "## Ablations" not in markdown  # lfg alone is not an ablation table
    assert "*" not in markdown


# ---------------------------------------------------------------------------------------- plot and files


def test_plot_summary_writes_a_png(tmp_path):
    summary = summarise(_mixed_rows())
    out = plot_summary(summary, tmp_path / "nested" / "plots" / "summary.png", title="run")
    assert out == tmp_path / "nested" / "plots" / "summary.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert out.stat().st_size > 1000


def test_plot_summary_refuses_an_empty_summary(tmp_path):
    with pytest.raises(ValueError):
        plot_summary({}, tmp_path / "x.png")


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG's IHDR chunk."""
    header = path.read_bytes()[:24]
    assert header[:8] == PNG_MAGIC
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")


def _green_pixels(path: Path) -> int:
    import cv2

    image = cv2.imread(str(path))  # BGR; matplotlib's tab:green is (44, 160, 44) in RGB
    return int(np.all(np.abs(image.astype(int) - (44, 160, 44)) <= 10, axis=2).sum())


def test_plots_grow_in_height_not_width_as_methods_are_added(tmp_path):
    rows = _mixed_rows()
    few = summarise([r for r in rows if r["method"] in ("fbe", "lfg")])
    many = summarise(rows)
    few_size = _png_size(plot_summary(few, tmp_path / "few.png"))
    many_size = _png_size(plot_summary(many, tmp_path / "many.png"))
    assert many_size[0] == few_size[0]
    assert many_size[1] > few_size[1]


def test_plot_paired_draws_the_differences_and_refuses_none(tmp_path):
    rows = _mixed_rows()
    summary = summarise(rows)
    paired = paired_differences(rows, metric="success")
    paired_spl = paired_differences(rows, metric="spl")
    assert paired_spl["lfg"].low > 0  # a gain beyond its interval, drawn green
    out = plot_paired(summary, paired, paired_spl, tmp_path / "paired.png", title="run")
    width, height = _png_size(out)
    assert width > 1000 and height > 300
    even = [dict(r, success=r["method"] == "fbe" or r["success"], spl=0.5) for r in rows
            if r["method"] in ("fbe", "lfg")]  # lfg as good as FBE: no interval excludes 0
    even_out = plot_paired(summarise(even), paired_differences(even, metric="success"),
                           paired_differences(even, metric="spl"), tmp_path / "even.png")
    assert _green_pixels(out) > _green_pixels(even_out) + 100  # both have the legend's green marker
    with pytest.raises(EvalReportError):
        plot_paired(summary, {}, {}, tmp_path / "none.png")


def test_plot_labels_mark_methods_with_fewer_episodes():
    assert _method_labels(["fbe", "lfg@6m"], [[100, 100], [67, 100]]) == ["fbe", "lfg@6m (67 + 100 ep.)"]
    assert _method_labels(["fbe", "lfg"], [[10], [10]]) == ["fbe", "lfg"]  # full methods keep bare names


def test_plot_worlds_shares_its_rows_among_worlds_and_refuses_what_it_cannot_draw(tmp_path):
    rows = _mixed_rows()
    gibson = [dict(r, world="gibson") for r in rows if r["method"] in ("fbe", "lfg")]
    one = _png_size(plot_worlds({"generated": rows}, tmp_path / "one.png"))
    two = _png_size(plot_worlds({"generated": rows, "Gibson": gibson}, tmp_path / "two.png"))
    assert two == one  # a world adds markers to the methods' rows, not panels or rows
    with pytest.raises(EvalReportError, match="no paired"):
        plot_worlds({"generated": [r for r in rows if r["method"] == "fbe"]}, tmp_path / "none.png")
    with pytest.raises(EvalReportError, match="worlds fit"):
        plot_worlds({f"w{i}": rows for i in range(5)}, tmp_path / "five.png")


def test_write_report_writes_files_that_round_trip(tmp_path):
    results = tmp_path / "out" / "results.jsonl"
    results.parent.mkdir()
    rows = _mixed_rows()
    write_jsonl(results, [json.dumps(r) for r in rows] + ['{"method": "fbe", "hou'])
    report_dir = tmp_path / "report"
    report = write_report(results, report_dir, title="Round trip")

    for name in ("summary.json", "summary.md", "summary.png", "paired.png"):
        assert (report_dir / name).stat().st_size > 0
    assert json.loads((report_dir / "summary.json").read_text()) == report
    assert report["episodes"] == len(rows)
    assert list(report["methods"]) == list(dict.fromkeys(r["method"] for r in rows))
    assert set(report["paired_vs_fbe"]) == set(report["methods"]) - {"fbe"}
    assert report["paired_vs_fbe"]["lfg"]["mean"] == pytest.approx(0.5)
    assert report["paired_spl_vs_fbe"]["lfg"]["mean"] == pytest.approx(0.25)  # 5 more wins at SPL 0.5
    markdown = (report_dir / "summary.md").read_text()
    assert markdown.startswith("# Round trip") and "Δ success vs FBE" in markdown and "Δ SPL vs FBE" in markdown
    assert _line_of(markdown, "Methods", "lfg").rstrip(" |").endswith("+25.0 [{:.1f}, {:.1f}]*".format(
        100 * report["paired_spl_vs_fbe"]["lfg"]["low"], 100 * report["paired_spl_vs_fbe"]["lfg"]["high"]))
    assert (report_dir / "summary.png").read_bytes()[:8] == PNG_MAGIC


def test_write_report_without_fbe_draws_no_paired_plot(tmp_path):
    rows = [r for r in _mixed_rows() if r["method"] != "fbe"]
    report = write_report_rows(rows, tmp_path, title="No baseline")
    assert report["paired_vs_fbe"] == {}
    assert (tmp_path / "summary.png").exists() and not (tmp_path / "paired.png").exists()


def test_write_report_refuses_empty_results(tmp_path):
    results = write_jsonl(tmp_path / "results.jsonl", [""])
    with pytest.raises(ValueError) as error:
        write_report(results, tmp_path / "report", title="none")
    assert error.value.reason == "empty"


def test_speed_is_episodes_per_minute_of_the_episodes_own_time():
    from lab.eval.report import speed_table

    rows = [make_row("fbe", "h1", i, True) | {"topology": "inproc", "wall_s": 3.0, "steps": 150} for i in range(4)]
    rows += [make_row("lfg", "h1", 0, True) | {"topology": "processes", "wall_s": 600.0, "steps": 300}]
    table = {(r["method"], r["topology"]): r for r in speed_table(rows)}
    assert table["fbe", "inproc"]["episodes_per_min"] == 20.0 and table["fbe", "inproc"]["steps_per_s"] == 50.0
    assert table["fbe", "inproc"]["minutes_per_100_episodes"] == 5.0
    assert table["lfg", "processes"]["episodes_per_min"] == 0.1 and table["lfg", "processes"]["episodes"] == 1


# ---------------------------------------------------------------------------------------- merged reports


def test_merge_results_renames_per_source_and_counts_each_episode_once(tmp_path):
    from lab.eval.report import merge_results

    first = write_jsonl(tmp_path / "a.jsonl", [json.dumps(make_row(m, "h", i, i < 2)) for m in ("fbe", "embedding")
                                               for i in range(4)])
    # a rerun of episode 3 (now a success) and a sweep run apart whose method must not mix with the default
    second = write_jsonl(tmp_path / "b.jsonl", [json.dumps(make_row("embedding", "h", 3, True, token="~9f"))])
    sweep = write_jsonl(tmp_path / "c.jsonl", [json.dumps(make_row("embedding", "h", i, True)) for i in range(4)])
    rows = merge_results([(first, {}), (second, {}), (sweep, {"embedding": "embedding-T0.2"})])
    summary = summarise(rows)
    assert {m: s["episodes"] for m, s in summary.items()} == {"fbe": 4, "embedding": 4, "embedding-T0.2": 4}
    assert summary["embedding"]["success"]["mean"] == pytest.approx(0.75)  # 2 + the rerun's success
    assert summary["embedding-T0.2"]["success"]["mean"] == 1.0
    with pytest.raises(EvalReportError, match="missing"):
        merge_results([(tmp_path / "nowhere.jsonl", {})])


def test_eval_report_command_writes_one_report_from_several_folders(tmp_path):
    import subprocess
    import sys

    for name, method in (("fbe-run", "fbe"), ("sweep-run", "oracle")):
        (tmp_path / name).mkdir()
        write_jsonl(tmp_path / name / "results.jsonl", [json.dumps(make_row(method, "h", i, i % 2 == 0 or
                                                                            method == "oracle")) for i in range(6)])
    out = tmp_path / "merged"
    command = [sys.executable, "-m", "lab.cli", "eval-report", str(tmp_path / "fbe-run"),
               f"{tmp_path / 'sweep-run'}:oracle=oracle@2m", "--out", str(out), "--title", "Merged"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1])["methods"] == {"fbe": 6, "oracle@2m": 6}
    markdown = (out / "summary.md").read_text()
    assert markdown.startswith("# Merged") and "| oracle@2m | 2 |" in markdown
    assert len(load_results(out / "results.jsonl")) == 12

    bad = subprocess.run([*command[:5], f"{tmp_path / 'sweep-run'}:oracle", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "a rename is OLD=NEW" in bad.stderr
    into_source = subprocess.run([*command[:4], str(out), "--out", str(out)], capture_output=True, text=True,
                                 timeout=120)
    assert into_source.returncode != 0 and "is one of the sources" in into_source.stderr


def test_the_code_versions_behind_each_method_are_counted_and_shown_once_any_is_recorded():
    old = [make_row("fbe", "a", i, True) for i in range(2)]
    new = [make_row("fbe", "a", 2, True, code_version="abc123"), make_row("lfg", "a", 0, True, code_version="abc123")]
    summary = summarise(old + new)
    assert summary["fbe"]["code_versions"] == {"unrecorded": 2, "abc123": 1}
    assert summary["lfg"]["code_versions"] == {"abc123": 1}
    assert "fbe unrecorded (2), abc123 (1); lfg abc123 (1)" in markdown_summary(summary, title="t")
    assert "Code versions" not in markdown_summary(summarise(old), title="t")


def test_worlds_table_puts_each_world_beside_the_others_with_paired_deltas():
    generated = [make_row("fbe", "a", i, i < 2) for i in range(4)] + \
        [make_row("oracle", "a", i, i < 3, score_audit=[[1, 1, 0], [0, 0, 1]]) for i in range(4)]
    gibson = [make_row("fbe", "g", i, i < 1) for i in range(2)]
    table = worlds_table({"generated": generated, "Gibson": gibson}).splitlines()
    assert table[0].startswith("| method | episodes | generated: success | SPL | Δ success | Δ SPL | score AUC | "
                               "Gibson: success |")
    fbe, oracle = table[2].split(" | "), table[3].split(" | ")
    assert fbe[:2] == ["| fbe", "4 + 2"] and fbe[2].startswith("50.0 [") and fbe[7].startswith("50.0 [")
    assert oracle[:2] == ["| oracle", "4 + 0"] and oracle[2].startswith("75.0 [")
    assert oracle[4].startswith("+25.0 [") and oracle[6] == "1.00 [1.00, 1.00]"
    assert oracle[7:] == ["", "", "", "", " |"]  # no Gibson episodes: empty cells


def test_eval_table_command_merges_each_worlds_folders_and_leaves_out_an_empty_world(tmp_path):
    import subprocess
    import sys

    for name, method in (("base", "fbe"), ("llm", "lfg")):
        (tmp_path / name).mkdir()
        write_jsonl(tmp_path / name / "results.jsonl",
                    [json.dumps(make_row(method, "h", i, i < 3)) for i in range(4)])
    out = tmp_path / "table.md"
    plot = tmp_path / "plots" / "record.png"
    done = subprocess.run([sys.executable, "-m", "lab.cli", "eval-table", "--out", str(out), "--plot", str(plot),
                           f"Gibson={tmp_path / 'base'},{tmp_path / 'llm'}", "generated="],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "no results for generated" in done.stderr
    assert out.read_text() == done.stdout
    assert _png_size(plot)[0] > 1000
    lines = done.stdout.splitlines()
    assert lines[0].startswith("| method | episodes | Gibson: success |") and "generated" not in lines[0]
    assert [line.split(" | ")[:2] for line in lines[2:]] == [["| fbe", "4"], ["| lfg", "4"]]
    readme = tmp_path / "README.md"
    readme.write_text(f"# Results\n\n{TABLE_START}\n| an old table |\n{TABLE_END}\n\nWhat it says.\n")
    into = subprocess.run([sys.executable, "-m", "lab.cli", "eval-table", "--into", str(readme),
                           f"Gibson={tmp_path / 'base'},{tmp_path / 'llm'}"], capture_output=True, text=True, timeout=120)
    assert into.returncode == 0, into.stderr
    assert readme.read_text() == f"# Results\n\n{TABLE_START}\n{done.stdout}{TABLE_END}\n\nWhat it says.\n"
    readme.write_text("no markers here\n")
    unmarked = subprocess.run([sys.executable, "-m", "lab.cli", "eval-table", "--into", str(readme),
                               f"Gibson={tmp_path / 'base'}"], capture_output=True, text=True, timeout=120)
    assert unmarked.returncode != 0 and "no_markers" in unmarked.stderr
    assert readme.read_text() == "no markers here\n"  # left as it was
    bad = subprocess.run([sys.executable, "-m", "lab.cli", "eval-table", str(tmp_path / "base")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "a world is NAME=FOLDER" in bad.stderr


def test_episodes_with_a_step_decided_on_a_timeout_are_counted_and_warned_about():
    rows = [make_row("fbe", "a", 0, True, timed_out_steps=0), make_row("fbe", "a", 1, True),
            make_row("lfg", "a", 0, True, timed_out_steps=3, timed_out_by={"scores": 2, "detections": 1}),
            make_row("lfg", "a", 1, False, timed_out_steps=0, timed_out_by={}),
            make_row("lfg", "a", 2, True, timed_out_steps=1)]  # a row from before timed_out_by
    summary = summarise(rows)
    assert (summary["fbe"]["timed_out_episodes"], summary["lfg"]["timed_out_episodes"]) == (0, 2)
    assert summary["lfg"]["timed_out_by"] == {"detections": 1, "scores": 2} and summary["fbe"]["timed_out_by"] == {}
    assert "decided on a timeout" in markdown_summary(summary, title="t") and \
        "lfg 2 of 3 (steps given up on detections 1, scores 2)" in markdown_summary(summary, title="t")
    assert "lfg (Gibson) 2 of 3 (steps given up on detections 1, scores 2)" in worlds_table({"Gibson": rows})
    assert "timeout" not in markdown_summary(summarise(rows[:2]), title="t") + worlds_table({"Gibson": rows[:2]})


# ------------------------------------------------------------------------------------ episode by episode


def test_episode_outcomes_count_the_episodes_that_change_hands():
    fbe = [True, True, False, False, True]
    rows = [make_row("fbe", f"h{i % 2}", i, s, token="~aa", turn_backs=2 + 10 * (not s)) for i, s in enumerate(fbe)]
    # random wins episodes 2 and 3 (in two houses), loses 0, ends 4 after the same steps and path, and 1 after others
    rows += [make_row("random", f"h{i % 2}", i, s, token="~bb", steps=120 if i == 4 else 99)
             for i, s in enumerate([False, True, True, True, True])]
    rows += [make_row("random", "h1", 7, True)]  # an episode FBE did not run is left out
    outcome = episode_outcomes(rows)["random"]
    assert outcome == {"episodes": 5, "won": 2, "lost": 1, "identical": 1, "houses_won": 2, "sign_test_p": 1.0,
                       "baseline_turn_backs_won": 12.0, "baseline_turn_backs_lost": 2.0}
    assert episode_outcomes(rows, baseline="oracle") == {}
    # ten episodes won and none lost is a split a fair coin gives once in 512 (two-sided); none changed: no p
    lopsided = [make_row("fbe", "h", i, False) for i in range(10)] + [make_row("lfg", "h", i, True) for i in range(10)]
    assert episode_outcomes(lopsided)["lfg"]["sign_test_p"] == pytest.approx(2 / 1024)
    assert episode_outcomes(lopsided[:10] + [make_row("lfg", "h", 0, False)])["lfg"]["sign_test_p"] is None


def test_outcome_spread_counts_episodes_that_end_differently_among_methods():
    rows = [make_row("fbe", "h", i, s) for i, s in enumerate([True, True, False, False])]
    rows += [make_row("random", "h", i, s) for i, s in enumerate([True, False, True, False])]
    rows += [make_row("oracle", "g", 0, True)]
    spread = outcome_spread(rows, ["fbe", "random"])
    assert spread == {"methods": ["fbe", "random"], "episodes": 4, "split": 2, "split_houses": 1,
                      "all_succeed": 1, "all_fail": 1, "success_in_split": {"fbe": 1, "random": 1}}
    assert outcome_spread(rows, ["fbe", "oracle"])["episodes"] == 0  # no episode both ran
    with pytest.raises(EvalReportError, match="no rows for lfg"):
        outcome_spread(rows, ["fbe", "lfg"])
    del rows[0]["success"]
    with pytest.raises(EvalReportError, match="row 0 has no 'success'"):
        episode_outcomes(rows)


def test_eval_pairs_command_prints_won_and_lost_and_names_bad_input(tmp_path):
    import subprocess
    import sys

    write_jsonl(tmp_path / "results.jsonl",
                [json.dumps(make_row("fbe", "h", i, i < 2)) for i in range(4)]
                + [json.dumps(make_row("lfg", "h", i, i > 0)) for i in range(4)])
    done = subprocess.run([sys.executable, "-m", "lab.cli", "eval-pairs", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("| method | episodes | won vs fbe | lost |")
    assert lines[2].split(" | ")[:5] == ["| lfg", "4", "2", "1", "1.00"]  # exact McNemar p of 2 won, 1 lost
    assert "differently in 3 (houses: 1)" in done.stdout and "fbe 1, lfg 2" in done.stdout
    alone = subprocess.run([sys.executable, "-m", "lab.cli", "eval-pairs", str(tmp_path), "--methods", "oracle"],
                           capture_output=True, text=True, timeout=120)
    assert alone.returncode != 0 and "no method shares an episode with 'fbe'" in alone.stderr
    assert "no rows for oracle" in alone.stderr  # a named method without rows is an error, not dropped
    missing = subprocess.run([sys.executable, "-m", "lab.cli", "eval-pairs", str(tmp_path / "nowhere")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode != 0 and "does not exist" in missing.stderr
