"""The `lfg` command: router, houses, episodes, the whole stack, and the benchmark.

Each subcommand lives in a module of lab/commands; this one assembles the parser and runs what was asked.
"""

from __future__ import annotations

import argparse
import os
import sys

from lab.commands import benchmarks, episodes, evals, gibson, reports
from shared.logs import configure_logging

# the subcommands in the order `lfg --help` lists them
SUBCOMMANDS = (
    episodes.add_router,
    episodes.add_house,
    gibson.add_gibson,
    episodes.add_episode,
    episodes.add_up,
    episodes.add_replay,
    benchmarks.add_bench,
    evals.add_eval_speed,
    benchmarks.add_llm_bias,
    benchmarks.add_llm_audit,
    benchmarks.add_llm_affinity,
    reports.add_eval_report,
    reports.add_eval_pairs,
    reports.add_eval_table,
    reports.add_eval_compare,
    reports.add_eval_curve,
    evals.add_eval,
    evals.add_score_auc,
    benchmarks.add_bench_llm,
    benchmarks.add_bench_detector,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfg", description="LFG-Nav: language-guided frontier exploration")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error, not one line")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging("lfg", os.environ.get("LFG_LOG_LEVEL", "WARNING"))
    try:
        return args.fn(args)
    except KeyboardInterrupt:
        print(f"lfg {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # whatever a command did not name itself: one line, the traceback on --debug
        if args.debug:
            raise
        print(f"lfg {args.command}: {type(exc).__name__}: {exc} (--debug shows where)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
