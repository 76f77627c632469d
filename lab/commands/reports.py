"""`lfg eval-report`, `eval-pairs`, `eval-table`, `eval-compare` and `eval-curve`: reports read from finished
evals' rows."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lab.commands import Subparsers

_SOURCES_HELP = "eval output folders or results.jsonl files"


def add_eval_report(sub: Subparsers) -> None:
    p = sub.add_parser("eval-report", help="one report from the results of several evals (e.g. a sweep run apart)")
    p.add_argument("sources", nargs="+", metavar="FOLDER[:OLD=NEW,...]",
                   help=f"{_SOURCES_HELP}; OLD=NEW renames a method of that source")
    p.add_argument("--out", required=True, help="folder for the merged results.jsonl and the summary files")
    p.add_argument("--title", default="LFG-Nav eval")
    p.set_defaults(fn=_cmd_eval_report)


def add_eval_pairs(sub: Subparsers) -> None:
    p = sub.add_parser("eval-pairs", help="episodes each method won and lost against a baseline, "
                                          "and how many end differently among them all")
    p.add_argument("sources", nargs="+", metavar="FOLDER[:OLD=NEW,...]",
                   help=f"{_SOURCES_HELP}, merged as eval-report does")
    p.add_argument("--baseline", default="fbe")
    p.add_argument("--methods", help="comma-separated methods to compare (default: all sharing episodes)")
    p.set_defaults(fn=_cmd_eval_pairs)


def add_eval_table(sub: Subparsers) -> None:
    p = sub.add_parser("eval-table", help="one markdown line per method over several worlds (the record table)")
    p.add_argument("worlds", nargs="+", metavar="NAME=FOLDER[,FOLDER...]",
                   help="a world's name and the eval folders (or results.jsonl files) merged for it")
    p.add_argument("--out", help="also write the table to this file")
    p.add_argument("--into", metavar="MARKDOWN",
                   help="also put it between the record-table markers of this file (docs/evaluation.md)")
    p.add_argument("--plot", metavar="PNG", help="also draw the paired Δ success and Δ SPL against FBE per world")
    p.set_defaults(fn=_cmd_eval_table)


def add_eval_compare(sub: Subparsers) -> None:
    p = sub.add_parser("eval-compare", help="whether two evals' episodes came out the same, field by field "
                                            "(exit 1 if any differs)")
    p.add_argument("before", metavar="BEFORE", help="an eval folder or results.jsonl (e.g. the committed record)")
    p.add_argument("after", metavar="AFTER", help="another (e.g. a rerun of some of its episodes)")
    p.add_argument("--methods", help="comma-separated methods to compare (default: all in both)")
    p.set_defaults(fn=_cmd_eval_compare)


def add_eval_curve(sub: Subparsers) -> None:
    p = sub.add_parser("eval-curve", help="Δ success and Δ SPL against FBE as a function of the scorer's AUC, "
                                          "per world and planner rule (curve.md, curve.png, curve.json)")
    p.add_argument("--results", nargs="+", required=True, metavar="FOLDER[:OLD=NEW,...]",
                   help=f"{_SOURCES_HELP}, merged as eval-report does")
    p.add_argument("--auc", nargs="+", default=[], metavar="JSONL",
                   help="lines of `lfg score-auc`: the AUC of the scorers not of known quality (embedding, ...)")
    p.add_argument("--out", required=True, help="folder for curve.md, curve.png and curve.json")
    p.add_argument("--methods", default=None, help="comma-separated labels to draw (FBE always): default, all")
    p.add_argument("--shared-episodes", action="store_true",
                   help="only the episodes every method of a world ran (points that differ in the scorer alone)")
    p.add_argument("--title", default="LFG-Nav: paired differences against FBE by score AUC")
    p.set_defaults(fn=_cmd_eval_curve)


def _parse_report_source(spec: str) -> tuple[Path, dict[str, str]]:
    """FOLDER or FOLDER:OLD=NEW[,OLD=NEW...]; a folder stands for its results.jsonl."""
    folder, _, renames = spec.partition(":")
    mapping: dict[str, str] = {}
    for pair in filter(None, renames.split(",")):
        old, sep, new = pair.partition("=")
        if not (sep and old.strip() and new.strip()):
            raise SystemExit(f"lfg eval-report: {spec!r}: a rename is OLD=NEW, e.g. {folder}:embedding=embedding-T0.2")
        mapping[old.strip()] = new.strip()
    path = Path(folder)
    return (path / "results.jsonl" if path.is_dir() else path), mapping


def _cmd_eval_report(args: argparse.Namespace) -> int:
    from lab.eval.report import write_report_rows
    from lab.eval.results import EvalReportError, merge_results, refused_rows

    sources = [_parse_report_source(spec) for spec in args.sources]
    out = Path(args.out)
    merged = out / "results.jsonl"
    if any(path.resolve() == merged.resolve() for path, _ in sources):
        raise SystemExit(f"lfg eval-report: --out {out} is one of the sources; write the report elsewhere")
    try:
        rows = merge_results(sources)
        out.mkdir(parents=True, exist_ok=True)
        merged.write_text("".join(json.dumps(row) + "\n" for row in rows), encoding="utf-8")
        refused = [{**row, "method": renames.get(row.get("method"), row.get("method"))}
                   for path, renames in sources for row in refused_rows(path)]
        report = write_report_rows(rows, out, title=args.title, refused=refused)
    except EvalReportError as exc:
        raise SystemExit(f"lfg eval-report: {exc}") from None
    print(json.dumps({"out": str(out), "episodes": report["episodes"],
                      "methods": {m: s["episodes"] for m, s in report["methods"].items()}}), flush=True)
    return 0


def _cmd_eval_pairs(args: argparse.Namespace) -> int:
    from lab.eval.pairs import episode_outcomes, outcome_spread, outcomes_table
    from lab.eval.results import EvalReportError, merge_results

    try:
        rows = merge_results([_parse_report_source(spec) for spec in args.sources])
        outcomes = episode_outcomes(rows, baseline=args.baseline)
        if args.methods:
            wanted = [m.strip() for m in args.methods.split(",") if m.strip()]
            unknown = [m for m in wanted if m not in outcomes]
            if unknown:  # a typo must not silently shrink the comparison
                raise EvalReportError("no_pairs", f"no method shares an episode with {args.baseline!r}: "
                                                  f"no rows for {', '.join(unknown)}")
            outcomes = {m: outcomes[m] for m in wanted}
        if not outcomes:
            raise EvalReportError("no_pairs", f"no method shares an episode with {args.baseline!r}")
        spread = outcome_spread(rows, [args.baseline, *outcomes])
    except EvalReportError as exc:
        raise SystemExit(f"lfg eval-pairs: {exc}") from None
    print(outcomes_table(outcomes, args.baseline), end="")
    print(f"\nEpisodes all {len(spread['methods'])} methods ran: {spread['episodes']}; they end alike for all in "
          f"{spread['all_succeed']} (all succeed) and {spread['all_fail']} (all fail), differently in "
          f"{spread['split']} (houses: {spread['split_houses']}), where the successes are "
          + ", ".join(f"{m} {n}" for m, n in spread["success_in_split"].items()) + ".", flush=True)
    return 0


def _cmd_eval_table(args: argparse.Namespace) -> int:
    from lab.eval.plots import plot_worlds
    from lab.eval.results import EvalReportError, merge_results
    from lab.eval.tables import embed_table, worlds_table

    worlds: dict[str, list[dict]] = {}
    for spec in args.worlds:
        name, sep, folders = spec.partition("=")
        if not (sep and name.strip()):
            raise SystemExit(f"lfg eval-table: {spec!r}: a world is NAME=FOLDER[,FOLDER...], "
                             "e.g. Gibson=runs/eval/gibson")
        if not folders.strip():
            print(f"lfg eval-table: no results for {name.strip()}, left out", file=sys.stderr)
            continue
        try:
            worlds[name.strip()] = merge_results([_parse_report_source(f) for f in folders.split(",") if f])
        except EvalReportError as exc:
            raise SystemExit(f"lfg eval-table: {exc}") from None
    table = worlds_table(worlds)
    if args.plot:
        try:
            plot_worlds(worlds, Path(args.plot), title="Paired differences against FBE, 95% intervals")
        except EvalReportError as exc:
            raise SystemExit(f"lfg eval-table: {exc}") from None
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table, encoding="utf-8")
    if args.into:
        try:
            embed_table(Path(args.into), table)
        except (OSError, EvalReportError) as exc:
            raise SystemExit(f"lfg eval-table: {exc}") from None
    print(table, end="", flush=True)
    return 0


def _cmd_eval_compare(args: argparse.Namespace) -> int:
    """0: every episode in both files came out the same; 1: one differs, or a method has no episode in both;
    2: a file cannot be read."""
    from lab.eval.compare import compare_runs, comparison_text, load_rows, unpaired_methods
    from lab.eval.results import EvalReportError

    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None
    try:
        before, after = load_rows(Path(args.before)), load_rows(Path(args.after))
        comparisons = compare_runs(before, after, methods)
    except EvalReportError as exc:
        print(f"lfg eval-compare: {exc}", file=sys.stderr)
        return 2
    if not comparisons:
        print("lfg eval-compare: no method has rows in both files", file=sys.stderr)
        return 1
    print(comparison_text(comparisons), end="", flush=True)
    if not args.methods:
        for side, methods in unpaired_methods(before, after).items():
            if methods:
                print(f"in {side} only, not compared: {', '.join(methods)}", flush=True)
    return 0 if all(c.identical for c in comparisons.values()) else 1


def _cmd_eval_curve(args: argparse.Namespace) -> int:
    from lab.eval.curve import curve_json, curve_markdown, curve_points, curve_table, load_measured_auc, rule_lines
    from lab.eval.curve_plot import plot_curve
    from lab.eval.results import EvalReportError, merge_results

    out = Path(args.out)
    try:
        rows = merge_results([_parse_report_source(spec) for spec in args.results])
        if args.methods:
            wanted = {*args.methods.split(","), "fbe"}
            rows = [row for row in rows if row.get("method") in wanted]
        measured = load_measured_auc(Path(path) for path in args.auc)
        points = curve_points(rows, measured, shared_only=args.shared_episodes)
        if not points:
            raise EvalReportError("empty", "no method besides FBE in the results")
    except (OSError, EvalReportError) as exc:
        raise SystemExit(f"lfg eval-curve: {exc}") from None
    lines = rule_lines(points)
    out.mkdir(parents=True, exist_ok=True)
    (out / "curve.md").write_text(curve_markdown(points, lines, title=args.title), encoding="utf-8")
    (out / "curve.json").write_text(json.dumps(curve_json(points, lines), indent=2) + "\n", encoding="utf-8")
    print(curve_table(points), end="", flush=True)
    try:
        plot_curve(points, out / "curve.png", title=args.title)
    except EvalReportError as exc:  # the table still says what there is (e.g. scorers whose AUC is not given)
        print(f"lfg eval-curve: no curve.png: {exc}", file=sys.stderr)
    return 0
