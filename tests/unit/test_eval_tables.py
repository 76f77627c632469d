"""The markdown of the eval reports (lab/eval/tables.py): summary.md, the record table over worlds and
`lfg eval-table`."""

from __future__ import annotations

import json
import re

from lab.eval.stats import paired_differences
from lab.eval.summary import summarise
from lab.eval.tables import TABLE_END, TABLE_START, markdown_summary, worlds_table
from tests.unit.eval_rows import line_of, make_row, mixed_rows, png_size, write_jsonl

# -------------------------------------------------------------------------------------------- summary.md


def test_markdown_summary_tables_paper_figures_and_markers():
    rows = mixed_rows()
    summary = summarise(rows)
    paired = paired_differences(rows)
    assert paired["lfg"].low > 0 and paired["greedy"].low < 0 < paired["greedy"].high
    markdown = markdown_summary(summary, title="Eval run", paired=paired, world="procedural")
    assert markdown.startswith("# Eval run")
    assert "procedural" in markdown
    assert "Δ success vs FBE" in markdown

    fbe_line = line_of(markdown, "Methods", "fbe")
    lfg_line = line_of(markdown, "Methods", "lfg")
    greedy_line = line_of(markdown, "Methods", "greedy")
    assert "| 10 |" in fbe_line
    assert "61.1 / 34.0" in fbe_line and "68.9 / 36.0" in lfg_line and "54.4 / 26.9" in greedy_line
    assert _percent_text(summary["fbe"]["success"]) in fbe_line
    assert re.search(r"\+50\.0 \[[0-9.]+, [0-9.]+\]\*", lfg_line)
    assert "*" not in greedy_line
    assert "+10.0 [" in greedy_line
    assert "*" not in fbe_line

    no_cot_line = line_of(markdown, "Ablations", "no-cot")
    assert "62.3" in no_cot_line
    assert "68.9" in line_of(markdown, "Ablations", "lfg")
    assert line_of(markdown, "Ablations", "my-variant")  # a method outside table 1 goes with the ablations

    sweep = markdown.split("## Cluster threshold sweep", 1)[1]
    assert sweep.index("| lfg@2m |") < sweep.index("| lfg@3m |")  # sorted by threshold
    assert "| lfg@3m | 3 |" in sweep
    assert "| lfg@3m |" not in markdown.split("## Cluster threshold sweep", 1)[0]


def _percent_text(figure: dict[str, float]) -> str:
    return f"{100 * figure['mean']:.1f} [{100 * figure['low']:.1f}, {100 * figure['high']:.1f}]"


def test_markdown_figures_are_formatted_with_intervals():
    rows = [make_row("fbe", "h", i, i < 8, dtg_m=1.0 + i / 10) for i in range(10)]
    markdown = markdown_summary(summarise(rows), title="t")
    line = line_of(markdown, "Methods", "fbe")
    assert "80.0 [49.0, 94.3]" in line  # Wilson, in percent
    assert re.search(r"\| 1\.45 \[\d\.\d\d, \d\.\d\d\] \|", line)  # DTG in metres, two decimals


def test_markdown_without_sweep_or_paired_has_neither():
    rows = [make_row(m, "h", i, i < 3) for m in ("fbe", "lfg") for i in range(5)]
    markdown = markdown_summary(summarise(rows), title="t")
    assert "Cluster threshold sweep" not in markdown
    assert "Δ success" not in markdown
    assert "## Ablations" not in markdown  # lfg alone is not an ablation table
    assert "*" not in markdown


# ------------------------------------------------------------------------------------------ record table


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
    assert png_size(plot)[0] > 1000
    lines = done.stdout.splitlines()
    assert lines[0].startswith("| method | episodes | Gibson: success |") and "generated" not in lines[0]
    assert [line.split(" | ")[:2] for line in lines[2:]] == [["| fbe", "4"], ["| lfg", "4"]]
    readme = tmp_path / "README.md"
    readme.write_text(f"# Results\n\n{TABLE_START}\n| an old table |\n{TABLE_END}\n\nWhat it says.\n")
    into = subprocess.run([sys.executable, "-m", "lab.cli", "eval-table", "--into", str(readme),
                           f"Gibson={tmp_path / 'base'},{tmp_path / 'llm'}"],
                          capture_output=True, text=True, timeout=120)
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
