"""Episode by episode (lab/eval/pairs.py): the episodes each method won and lost against a baseline, and
`lfg eval-pairs`."""

from __future__ import annotations

import json

import pytest

from lab.eval.pairs import episode_outcomes, outcome_spread
from lab.eval.results import EvalReportError
from tests.unit.eval_rows import make_row, write_jsonl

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
