"""`lfg bench`, `lfg bench-llm` and the studies of an LLM answer cache (`lfg llm-bias`, `llm-audit`,
`llm-affinity`)."""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
from pathlib import Path

from lab.commands import Subparsers

_CACHE_HELP = "an answer cache (.sqlite) or an eval folder holding llm-cache.sqlite"


def add_bench(sub: Subparsers) -> None:
    p = sub.add_parser("bench", help="steps per second of the whole stack in lockstep mode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-size", default="160x120")
    p.add_argument("--console", action="store_true", help="instead: steps per second with and without the live "
                   "console attached, the same seeds both ways")
    p.set_defaults(fn=_cmd_bench)


def add_llm_bias(sub: Subparsers) -> None:
    p = sub.add_parser("llm-bias", help="mean pos and neg of cached answers by the place a cluster had in the prompt")
    p.add_argument("cache", help=_CACHE_HELP)
    p.add_argument("--max-clusters", type=int, default=6, help="pool larger sets into this size")
    p.set_defaults(fn=_cmd_llm_cache)


def add_llm_audit(sub: Subparsers) -> None:
    p = sub.add_parser("llm-audit",
                       help="share of cached reasonings naming a cluster not shown or the example's object")
    p.add_argument("cache", help=_CACHE_HELP)
    p.set_defaults(fn=_cmd_llm_cache)


def add_llm_affinity(sub: Subparsers) -> None:
    p = sub.add_parser("llm-affinity", help="cached votes for clusters whose labels share the goal's rooms, "
                                            "raw and at equal place in the prompt")
    p.add_argument("cache", help=_CACHE_HELP)
    p.add_argument("--threshold", type=float, default=0.5,
                   help="a label's recipe affinity to the goal at which its cluster is on the goal's side")
    p.add_argument("--resamples", type=int, default=1000, help="bootstrap draws over answered sets")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(fn=_cmd_llm_cache)


def add_bench_detector(sub: Subparsers) -> None:
    p = sub.add_parser("bench-detector", help="milliseconds a frame of the ssd detector on real photographs")
    p.add_argument("--sizes", default="160x120,320x240,640x480", help="frame sizes WIDTHxHEIGHT")
    p.add_argument("--frames", type=int, default=20, help="frames timed per size, after one to warm up")
    p.add_argument("--threads", type=int, default=2)
    p.set_defaults(fn=_cmd_bench_detector)


def _cmd_bench_detector(args: argparse.Namespace) -> int:
    from lab.bench import run_detector_bench

    sizes = [tuple(int(v) for v in size.lower().split("x")) for size in args.sizes.split(",") if size]
    for line in run_detector_bench(sizes, frames=args.frames, threads=args.threads):
        print(json.dumps(line), flush=True)
    return 0


def add_bench_llm(sub: Subparsers) -> None:
    p = sub.add_parser("bench-llm", help="LLM benchmarks: planner latency vs LLM delay; cost per variant")
    p.add_argument("what", choices=["latency", "cost"])
    p.add_argument("--episodes", type=int, default=3, help="latency: episodes per delay")
    p.add_argument("--delays-s", default="0,3", help="latency: LLM delays per request to compare")
    p.add_argument("--reply", choices=["first", "blank"], default="first",
                   help="latency: the scripted model names cluster 1 (steers the robot) or nothing (FBE paths)")
    p.add_argument("--variants", default="lfg,only-positive,no-cot,ask,greedy,logprobs,random,embedding")
    p.add_argument("--sets", type=int, default=4, help="cost: cluster sets (one generated house each)")
    p.add_argument("--threshold-m", type=float, default=3.0, help="cost: the houses' cluster threshold")
    p.add_argument("--n-samples", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(fn=_cmd_bench_llm)


def _cmd_bench(args: argparse.Namespace) -> int:
    from lab.bench import run_bench, run_console_bench

    if args.console:
        print(json.dumps(run_console_bench(episodes=args.episodes, seed=args.seed)), flush=True)
        return 0
    print(json.dumps(run_bench(episodes=args.episodes, seed=args.seed, frame_size=args.frame_size)), flush=True)
    return 0


def _cmd_bench_llm(args: argparse.Namespace) -> int:
    from lab.bench import run_llm_cost_bench, run_llm_latency_bench

    if args.what == "latency":
        delays = tuple(float(d) for d in args.delays_s.split(","))
        report = run_llm_latency_bench(delays, episodes=args.episodes, seed=args.seed, reply=args.reply)
    else:
        variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
        report = run_llm_cost_bench(variants, sets=args.sets, seed=args.seed, n_samples=args.n_samples,
                                    threshold_m=args.threshold_m)
    print(json.dumps(report), flush=True)
    return 0


def _cmd_llm_cache(args: argparse.Namespace) -> int:
    """`lfg llm-bias`, `llm-audit` and `llm-affinity`: one JSON line per variant (and set size) of a cache study."""
    from lab.labelaffinity import affinity_study
    from services.llm.cache import position_profile, reasoning_audit

    path = Path(args.cache)
    path = path / "llm-cache.sqlite" if path.is_dir() else path
    try:
        if args.command == "llm-bias":
            lines = position_profile(path, max_clusters=args.max_clusters)
        elif args.command == "llm-affinity":
            lines = affinity_study(path, threshold=args.threshold, resamples=args.resamples, seed=args.seed)
        else:
            lines = reasoning_audit(path)
    except (FileNotFoundError, ValueError, sqlite3.Error) as exc:
        print(f"lfg {args.command}: {exc}", file=sys.stderr)
        return 2
    for line in lines:
        print(json.dumps(line), flush=True)
    return 0
