"""Per-method figures of the eval reports (lab/eval/summary.py): means, turn-backs, thresholds, code
versions, timeouts and speed."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from lab.eval.summary import summarise
from lab.eval.tables import markdown_summary, worlds_table
from tests.unit.eval_rows import line_of, make_row

# --------------------------------------------------------------------------------------------- summarise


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
    assert "| 1.5 (2) |" in line_of(markdown, "Methods", "lfg")  # 2 of its 3 episodes counted
    assert "| — |" in line_of(markdown, "Methods", "fbe")
    complete = summarise([make_row("fbe", "h", i, True, turn_backs=i) for i in range(3)])
    assert "| 1.0 |" in line_of(markdown_summary(complete, title="t"), "Methods", "fbe")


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


def test_the_code_versions_behind_each_method_are_counted_and_shown_once_any_is_recorded():
    old = [make_row("fbe", "a", i, True) for i in range(2)]
    new = [make_row("fbe", "a", 2, True, code_version="abc123"), make_row("lfg", "a", 0, True, code_version="abc123")]
    summary = summarise(old + new)
    assert summary["fbe"]["code_versions"] == {"unrecorded": 2, "abc123": 1}
    assert summary["lfg"]["code_versions"] == {"abc123": 1}
    assert "fbe unrecorded (2), abc123 (1); lfg abc123 (1)" in markdown_summary(summary, title="t")
    assert "Code versions" not in markdown_summary(summarise(old), title="t")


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


# ------------------------------------------------------------------------------------------------- speed


def test_speed_is_episodes_per_minute_of_the_episodes_own_time():
    from lab.eval.summary import speed_table

    rows = [make_row("fbe", "h1", i, True) | {"topology": "inproc", "wall_s": 3.0, "steps": 150} for i in range(4)]
    rows += [make_row("lfg", "h1", 0, True) | {"topology": "processes", "wall_s": 600.0, "steps": 300}]
    table = {(r["method"], r["topology"]): r for r in speed_table(rows)}
    assert table["fbe", "inproc"]["episodes_per_min"] == 20.0 and table["fbe", "inproc"]["steps_per_s"] == 50.0
    assert table["fbe", "inproc"]["minutes_per_100_episodes"] == 5.0
    assert table["lfg", "processes"]["episodes_per_min"] == 0.1 and table["lfg", "processes"]["episodes"] == 1


def test_topologies_are_compared_on_the_episodes_both_ran_only():
    from lab.eval.summary import topology_ratios

    # inproc ran 4 episodes, the first two long; processes only those two, 10% slower each
    inproc = [make_row("fbe", "h1", i, True) | {"topology": "inproc", "wall_s": w, "steps": s, "job": f"h1|{i}"}
              for i, (w, s) in enumerate([(10.0, 400), (10.0, 400), (1.0, 40), (1.0, 40)])]
    processes = [make_row("fbe", "h1", i, True) | {"topology": "processes", "wall_s": 11.0, "steps": s,
                                                   "job": f"h1|{i}"} for i, s in enumerate([400, 399])]
    lone = make_row("lfg", "h1", 0, True) | {"topology": "inproc", "wall_s": 9.0, "steps": 9, "job": "h1|0"}
    [ratio] = topology_ratios(inproc + processes + [lone])
    assert ratio["method"] == "fbe" and ratio["episodes"] == 2 and ratio["same_steps"] == 1
    assert ratio["processes_over_inproc"] == round(20 / 22, 3)  # over all four inproc episodes it would be 0.5
