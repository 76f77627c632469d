"""`lfg eval-compare` (lab/eval/compare.py): two evals' rows paired by (method, job), field by field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lab.cli import main
from lab.eval.compare import IGNORED_FIELDS, compare_runs, differing_fields


def record_row(method: str, seed: int, **overrides: object) -> dict:
    """A row as `lfg eval` writes it for a generated house, run token and bookkeeping included."""
    row = {"method": method, "job": f"procedural||{seed}|0", "world": "procedural", "house": f"gen-{seed}",
           "episode_id": f"gen-{seed}-s{seed}-e0~773792", "episode_index": 0, "goal": "bed", "success": True,
           "spl": 0.3141040642724406, "soft_spl": 0.3141040642724406, "dtg_m": 0.0, "steps": 365,
           "path_length_m": 47.89999999999999, "geodesic_start_m": 15.045584678649902, "end_reason": "stop",
           "llm_requests": 0, "llm_tokens": 0, "llm_cache_hits": 0, "turn_backs": 11, "timed_out_steps": 0,
           "timed_out_by": {}, "wall_s": 9.51, "seed": seed, "topology": "inproc", "cluster_threshold_m": None,
           "code_version": "c2c6b3e636a9", "score_audit": [[1.0, 0.4, 0.1], [0.0, 0.2, 0.5]]}
    row.update(overrides)
    return row


def write_run(path: Path, rows: list[dict]) -> Path:
    """An eval folder's results.jsonl, or the file itself where `path` ends in .jsonl."""
    results = path if path.suffix == ".jsonl" else path / "results.jsonl"
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text("".join(json.dumps(row) + "\n" for row in rows), encoding="utf-8")
    return path


def compare(capsys, before: Path, after: Path, *options: str) -> tuple[int, str, str]:
    code = main(["eval-compare", str(before), str(after), *options])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def record(tmp_path) -> Path:
    return write_run(tmp_path / "record", [record_row(m, seed) for m in ("fbe", "random") for seed in range(5)])


def test_identical_rows_compare_equal_and_exit_0(tmp_path, capsys, record):
    rerun = write_run(tmp_path / "rerun", [record_row(m, seed) for m in ("fbe", "random") for seed in range(5)])
    code, out, _ = compare(capsys, record, rerun)
    assert code == 0
    assert out.splitlines() == ["fbe: 5 episodes compared, 0 differ", "random: 5 episodes compared, 0 differ"]


def test_a_changed_path_length_fails_and_names_the_field(tmp_path, capsys, record):
    rows = [record_row("fbe", seed) for seed in range(5)]
    rows[2]["path_length_m"] = 48.15
    code, out, _ = compare(capsys, record, write_run(tmp_path / "rerun.jsonl", rows), "--methods", "fbe")
    assert code == 1
    assert out.splitlines() == ["fbe: 5 episodes compared, 1 differs",
                                "  procedural||2|0: path_length_m 47.89999999999999 -> 48.15"]


def test_the_first_differing_fields_are_named_and_the_rest_counted(record, tmp_path, capsys):
    rows = [record_row("fbe", seed) for seed in range(5)]
    rows[0].update(success=False, spl=0.0, soft_spl=0.1, steps=500, end_reason="max_steps")
    code, out, _ = compare(capsys, record, write_run(tmp_path / "rerun", rows), "--methods", "fbe")
    assert code == 1
    assert out.splitlines()[1] == ("  procedural||0|0: success true -> false, spl 0.3141040642724406 -> 0.0, "
                                   "soft_spl 0.3141040642724406 -> 0.1 (+2 more: steps, end_reason)")


def test_run_bookkeeping_is_ignored(tmp_path, capsys, record):
    rows = [record_row("fbe", seed, wall_s=3.2, code_version="5b8a3cf1+changes", topology="processes",
                       llm_cache_hits=4, llm_requests=7, llm_tokens=900, episode_id=f"gen-{seed}-s{seed}-e0~0a1b2c",
                       worker="tcp://127.0.0.1:40123")
            for seed in range(5)]
    code, out, _ = compare(capsys, record, write_run(tmp_path / "rerun", rows), "--methods", "fbe")
    assert code == 0, out
    assert set(IGNORED_FIELDS) == {"wall_s", "code_version", "topology", "llm_requests", "llm_tokens",
                                   "llm_cache_hits", "worker"}
    assert differing_fields(record_row("fbe", 0), record_row("fbe", 0, wall_s=1.0)) == ()


def test_a_changed_episode_or_score_audit_is_a_difference():
    before = record_row("random", 0)
    assert differing_fields(before, record_row("random", 0, episode_id="gen-0-s0-e1~773792")) == ("episode_id",)
    assert differing_fields(before, record_row("random", 0, score_audit=[[1.0, 0.4, 0.1]])) == ("score_audit",)
    assert differing_fields(before, record_row("random", 0, timed_out_steps=2)) == ("timed_out_steps",)
    without = record_row("random", 0)
    del without["turn_backs"]  # a field the new row lacks differs from any value
    assert differing_fields(before, without) == ("turn_backs",)
    # one the record lacks came after it (rows gained language_misses so): nothing to compare it with
    assert differing_fields(without, before) == ()


def test_a_score_audit_compares_its_scores_within_a_tolerance_and_its_truth_exactly():
    before = record_row("embedding", 0)
    last_digit = [[1.0, 0.4001, 0.1], [0.0, 0.2, 0.4999]]  # a score on a rounding boundary, elsewhere
    assert differing_fields(before, record_row("embedding", 0, score_audit=last_digit)) == ()
    for changed in ([[1.0, 0.41, 0.1], [0.0, 0.2, 0.5]],  # a score that moved
                    [[0.0, 0.4, 0.1], [0.0, 0.2, 0.5]],  # the truth of a cluster
                    [[1.0, 0.4, 0.1]],  # a cluster fewer
                    None):
        assert differing_fields(before, record_row("embedding", 0, score_audit=changed)) == ("score_audit",)


def test_only_episodes_in_both_are_compared(tmp_path, capsys, record):
    rerun = write_run(tmp_path / "rerun", [record_row("fbe", seed) for seed in (0, 1)] + [record_row("fbe", 9)])
    code, out, _ = compare(capsys, record, rerun)
    assert code == 0
    assert out.splitlines() == ["fbe: 2 episodes compared, 0 differ (3 in BEFORE only, 1 in AFTER only)",
                                "in BEFORE only, not compared: random"]


def test_a_method_without_pairs_fails(tmp_path, capsys, record):
    rerun = write_run(tmp_path / "rerun", [record_row("fbe", seed) for seed in range(5)])
    code, out, _ = compare(capsys, record, rerun, "--methods", "fbe,lfg")
    assert code == 1
    assert out.splitlines() == ["fbe: 5 episodes compared, 0 differ", "lfg: no episode in both files"]
    elsewhere = write_run(tmp_path / "elsewhere", [record_row("fbe", seed) for seed in (7, 8)])
    code, out, _ = compare(capsys, record, elsewhere)  # the method is in both files, but none of its episodes
    assert code == 1 and out.splitlines()[0] == "fbe: no episode in both files"
    other = write_run(tmp_path / "other", [record_row("lfg", 0)])
    code, _, err = compare(capsys, record, other)
    assert code == 1 and "no method has rows in both files" in err


def test_a_rerun_row_counts_over_the_earlier_one():
    comparison = compare_runs([record_row("fbe", 0)], [record_row("fbe", 0, steps=1), record_row("fbe", 0)])["fbe"]
    assert comparison.compared == 1 and comparison.identical


def test_an_unreadable_file_exits_2(tmp_path, capsys, record):
    code, _, err = compare(capsys, record, tmp_path / "nowhere")
    assert code == 2 and "does not exist" in err
    torn = tmp_path / "torn.jsonl"
    torn.write_text('{"method": "fbe", \n' + json.dumps(record_row("fbe", 0)) + "\n", encoding="utf-8")
    code, _, err = compare(capsys, record, torn)
    assert code == 2 and "malformed_line" in err
