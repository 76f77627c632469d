"""The rows of results.jsonl (lab/eval/results.py): loading a partial file, merging several."""

from __future__ import annotations

import json
import logging

import pytest

from lab.eval.results import EvalReportError, load_results, refused_rows
from lab.eval.summary import summarise
from tests.unit.eval_rows import make_row, write_jsonl

# ----------------------------------------------------------------------------------------------- loading


def test_load_results_ignores_a_truncated_last_line_and_blank_lines(tmp_path, caplog):
    rows = [make_row("fbe", "h1", 0, True), make_row("lfg", "h1", 0, False)]
    path = write_jsonl(tmp_path / "results.jsonl",
                       [json.dumps(rows[0]), "", json.dumps(rows[1]), "   ", json.dumps(rows[0])[:40]])
    with caplog.at_level(logging.WARNING, logger="lab.eval.results"):
        loaded = load_results(path)
    assert loaded == rows
    assert any("malformed last line" in record.getMessage() for record in caplog.records)


def test_load_results_counts_each_job_once_and_leaves_refused_episodes_to_refused_rows(tmp_path):
    first = make_row("fbe", "h1", 0, False, job="procedural||0|0")
    rerun = make_row("fbe", "h1", 0, True, job="procedural||0|0")  # the same job again: its last row counts
    other = make_row("fbe", "h2", 1, True, job="procedural||1|0")
    refused = {"method": "fbe", "job": "file|b.json|0|0", "end_reason": "refused", "refusal": "not valid JSON"}
    path = write_jsonl(tmp_path / "results.jsonl", [json.dumps(r) for r in (first, other, refused, rerun, refused)])
    assert load_results(path) == [other, rerun]
    assert refused_rows(path) == [refused]
    assert summarise(load_results(path))["fbe"]["episodes"] == 2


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


# ----------------------------------------------------------------------------------------------- merging


def test_merge_results_renames_per_source_and_counts_each_episode_once(tmp_path):
    from lab.eval.results import merge_results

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
