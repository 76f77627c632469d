"""The files of one eval report (lab/eval/report.py) and `lfg eval-report`."""

from __future__ import annotations

import json

import pytest

from lab.eval.report import write_report, write_report_rows
from lab.eval.results import load_results
from tests.unit.eval_rows import PNG_MAGIC, line_of, make_row, mixed_rows, write_jsonl

# ------------------------------------------------------------------------------------------ report files


def test_write_report_writes_files_that_round_trip(tmp_path):
    results = tmp_path / "out" / "results.jsonl"
    results.parent.mkdir()
    rows = mixed_rows()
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
    assert line_of(markdown, "Methods", "lfg").rstrip(" |").endswith("+25.0 [{:.1f}, {:.1f}]*".format(
        100 * report["paired_spl_vs_fbe"]["lfg"]["low"], 100 * report["paired_spl_vs_fbe"]["lfg"]["high"]))
    assert (report_dir / "summary.png").read_bytes()[:8] == PNG_MAGIC


def test_write_report_without_fbe_draws_no_paired_plot(tmp_path):
    rows = [r for r in mixed_rows() if r["method"] != "fbe"]
    report = write_report_rows(rows, tmp_path, title="No baseline")
    assert report["paired_vs_fbe"] == {}
    assert (tmp_path / "summary.png").exists() and not (tmp_path / "paired.png").exists()


def test_write_report_refuses_empty_results(tmp_path):
    results = write_jsonl(tmp_path / "results.jsonl", [""])
    with pytest.raises(ValueError) as error:
        write_report(results, tmp_path / "report", title="none")
    assert error.value.reason == "empty"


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
