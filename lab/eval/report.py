"""The report of `lfg eval`: summary.json, summary.md, summary.png and paired.png in one folder.

Everything in it comes from the rows of results.jsonl alone (`lab.eval.results`), so a report can be rebuilt
from a partial or crashed run, or from several runs merged (`lfg eval-report`).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from lab.eval.plots import plot_paired, plot_summary
from lab.eval.results import EvalReportError, load_results, refused_rows
from lab.eval.stats import paired_differences
from lab.eval.summary import summarise
from lab.eval.tables import markdown_summary


def write_report(results_path: Path, out_dir: Path, *, title: str) -> dict:
    """summary.json, summary.md and summary.png from one results.jsonl."""
    rows = load_results(Path(results_path))
    if not rows:
        raise EvalReportError("empty", f"{results_path} holds no episodes")
    return write_report_rows(rows, out_dir, title=title, refused=refused_rows(Path(results_path)))


def write_report_rows(rows: Sequence[dict], out_dir: Path, *, title: str, refused: Sequence[dict] = ()) -> dict:
    """The report of rows from any source (one run's results.jsonl or several merged); `refused`, the rows of
    episodes the sim would not run, are counted apart and enter no metric."""
    if not rows:
        raise EvalReportError("empty", "no episodes to report on")
    summary = summarise(rows)
    paired = paired_differences(rows, baseline="fbe", metric="success")
    paired_spl = paired_differences(rows, baseline="fbe", metric="spl")
    world = ", ".join(dict.fromkeys(str(row["world"]) for row in rows if row.get("world")))
    report = {"title": title, "world": world, "episodes": len(rows), "methods": summary,
              "paired_vs_fbe": {method: interval.as_dict() for method, interval in paired.items()},
              "paired_spl_vs_fbe": {method: interval.as_dict() for method, interval in paired_spl.items()},
              "refused": dict(Counter(str(row.get("method")) for row in refused))}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    has_fbe = "fbe" in summary
    markdown = markdown_summary(summary, title=title, paired=paired if has_fbe else None, world=world,
                                paired_spl=paired_spl if has_fbe else None)
    if refused:
        reasons = Counter(str(row.get("refusal", "")) for row in refused).most_common(3)
        markdown += (f"\n{len(refused)} episodes the sim refused are left out of every figure above "
                     f"({', '.join(f'{m} {n}' for m, n in report['refused'].items())}); most common: "
                     + "; ".join(f"{reason} ({n})" for reason, n in reasons) + "\n")
    (out_dir / "summary.md").write_text(markdown, encoding="utf-8")
    plot_summary(summary, out_dir / "summary.png", title=title)
    if has_fbe and paired:
        plot_paired(summary, paired, paired_spl, out_dir / "paired.png",
                    title=f"{title}: paired differences against FBE")
    return report
