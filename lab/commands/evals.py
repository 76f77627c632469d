"""`lfg eval` (the paper's comparison: methods x episodes, results.jsonl and a report), `lfg eval-speed` and
`lfg score-auc` (what a scorer knows, on cluster sets that no path chose)."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from lab.commands import Subparsers
from lab.methods import METHODS, ORACLES
from services.planner.scoring import RULES
from services.sim.worlds import WORLDS


def add_eval_speed(sub: Subparsers) -> None:
    p = sub.add_parser("eval-speed", help="episodes per minute per method and topology of finished evals, and "
                                          "processes over inproc on the episodes both ran")
    p.add_argument("dirs", nargs="+", help="eval output folders (each with a results.jsonl)")
    p.set_defaults(fn=_cmd_eval_speed)


def add_eval(sub: Subparsers) -> None:
    p = sub.add_parser("eval", help="the paper's comparison: methods x episodes, results.jsonl and a report")
    p.add_argument("--methods", default="fbe,lfg,oracle",
                   help=f"comma separated: {', '.join([*METHODS, *ORACLES])}; NAME@Xm runs it at cluster "
                        "threshold X m (e.g. lfg@6m); oracle@aucA mixes the truth with noise to score AUC A "
                        "(e.g. oracle@auc0.7); NAME+RULE runs it under a planner rule (e.g. random+robust)")
    p.add_argument("--rule", choices=list(RULES), default=None,
                   help="the planner rule of every method without a +RULE of its own; a rule other than paper "
                        "is added to their names (random+robust)")
    p.add_argument("--world", choices=list(WORLDS), default="procedural")
    p.add_argument("--houses", default=None, help="gibson: folder of <Scene>.npz; file: folder of house files")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/eval")
    p.add_argument("--topology", choices=["processes", "inproc"], default=None,
                   help="each service in its own process (the default here) or all on threads of one process (the "
                        "default on a cluster: a worker that dies takes its whole stack with it)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run the episodes on the workers of the Dask cluster whose scheduler is at ADDRESS "
                        "(tcp://HOST:PORT; docs/evaluation.md, \"On a cluster\"); rows still go to OUT")
    p.add_argument("--cluster-threshold-m", type=float, default=None, help="default: the mapping setting (3 m)")
    p.add_argument("--scores-wait-s", type=float, default=10.0,
                   help="lockstep: how long a step may wait for the scores of a new cluster set")
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--plot-episodes", type=int, default=3,
                   help="draw the map, subgoals and path of the first N episodes of each method (OUT/trajectories)")
    p.add_argument("--turn", type=int, default=None, metavar="N",
                   help="run the methods in turns of N episodes each, so that a long run stopped at any point has "
                        "about as many episodes of each (default: one method's episodes, then the next's)")
    p.set_defaults(fn=_cmd_eval)


def add_score_auc(sub: Subparsers) -> None:
    p = sub.add_parser("score-auc", help="a scorer's score AUC on every house's whole cluster sets, apart from any "
                                         "path (scorers without a chat model, and the oracles)")
    p.add_argument("--methods", default="random,embedding,oracle@auc0.7,anti-oracle")
    p.add_argument("--world", choices=list(WORLDS), default="procedural")
    p.add_argument("--houses", default=None, help="gibson: folder of <Scene>.npz; file: folder of house files")
    p.add_argument("--episodes", type=int, default=50, help="the houses of the eval's first N episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cluster-threshold-m", type=float, default=3.0)
    p.set_defaults(fn=_cmd_score_auc)


def _cmd_score_auc(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from lab.eval.jobs import EvalError, episode_jobs, parse_methods
    from lab.eval.replay import replay_auc, replay_sets
    from services.sim.worlds import load_world
    from shared.config import SimSettings

    try:
        methods = parse_methods(args.methods)
        houses = _houses_dir(args)
        jobs = episode_jobs(args.world, args.episodes, args.seed, houses)
        camera = SimSettings().camera()
        sets = []
        for world, house, seed in tqdm(dict.fromkeys((j.world, j.house, j.seed) for j in jobs), desc="houses"):
            loaded = load_world(world, house, seed, houses or Path("."))
            sets += replay_sets(loaded.name, loaded.world, args.cluster_threshold_m, camera)
        figures = replay_auc(methods, sets, args.seed)
    except EvalError as exc:
        raise SystemExit(f"lfg score-auc: {exc}") from None
    for label, auc in figures.items():
        print(json.dumps({"method": label, "world": args.world, "sets": len(sets), **auc}), flush=True)
    return 0


def _houses_dir(args: argparse.Namespace) -> Path | None:
    """--houses, or for Gibson the sim's map folder."""
    if args.houses:
        return Path(args.houses)
    return Path(os.environ.get("LFG_SIM_GIBSON_DIR", "data/gibson-semmap")) if args.world == "gibson" \
        else None


def _cmd_eval_speed(args: argparse.Namespace) -> int:
    from lab.eval.results import load_results
    from lab.eval.summary import speed_table, topology_ratios

    every = []
    for folder in args.dirs:
        rows = load_results(Path(folder) / "results.jsonl")
        every += rows
        for line in speed_table(rows):
            print(json.dumps({"out": folder, **line}), flush=True)
    for line in topology_ratios(every):
        print(json.dumps({"compared": "processes/inproc", **line}), flush=True)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from lab.eval.jobs import EvalError, episode_jobs, parse_methods
    from lab.eval.report import write_report
    from lab.eval.run import run_eval

    out = Path(args.out)
    try:
        methods = parse_methods(args.methods, args.cluster_threshold_m, args.rule)
        houses = _houses_dir(args)
        jobs = episode_jobs(args.world, args.episodes, args.seed, houses)
        topology = args.topology or ("inproc" if args.cluster else "processes")
        run_eval(methods, jobs, out, houses_dir=houses, scores_wait_s=args.scores_wait_s, max_steps=args.max_steps,
                 topology=topology, plot_episodes=args.plot_episodes, turn=args.turn, cluster=args.cluster)
    except EvalError as exc:
        raise SystemExit(f"lfg eval: {exc}") from None
    report = write_report(out / "results.jsonl", out, title=f"LFG-Nav eval: {args.world}, {len(jobs)} episodes")
    print(json.dumps({"out": str(out), "episodes": report["episodes"],
                      "success": {m: round(s["success"]["mean"], 4) for m, s in report["methods"].items()},
                      "spl": {m: round(s["spl"]["mean"], 4) for m, s in report["methods"].items()}}), flush=True)
    return 0
