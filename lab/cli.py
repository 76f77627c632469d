"""The `lfg` command: router, houses, episodes, the whole stack, and the benchmark."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sqlite3
import sys
import time
from pathlib import Path
from typing import Any

from lab.methods import METHODS, ORACLES, method, scores_wait_env
from shared.config import BusSettings, SimSettings
from shared.logs import configure_logging

log = logging.getLogger("lfg")


def _cmd_router(args: argparse.Namespace) -> int:
    from shared.router import run_router

    run_router(listen=args.listen)
    return 0


def _cmd_house_generate(args: argparse.Namespace) -> int:
    from services.sim.generator import generate_house
    from services.sim.house import save_house

    house = generate_house(args.seed, name=args.name)
    save_house(house, args.out)
    if args.episodes:
        from services.sim.episodes import generate_episode
        from services.sim.house import episodes_path_for, save_episodes
        from services.sim.world import world_from_house

        world = world_from_house(house)
        camera = SimSettings().camera()  # goals the sim's camera can see, as the sim checks them
        episodes = [generate_episode(world, seed=args.seed * 1000 + i, episode_id=f"{house.name}-{i}", camera=camera)
                    for i in range(args.episodes)]
        save_episodes(episodes, episodes_path_for(Path(args.out)))
    print(json.dumps({"house": str(args.out), "name": house.name, "rooms": len(house.rooms),
                      "objects": len(house.objects), "episodes": args.episodes}))
    return 0


def _cmd_house_show(args: argparse.Namespace) -> int:
    from services.sim.house import load_house
    from services.sim.house_plot import draw_house

    house = load_house(args.house)
    out = Path(args.out) if args.out else Path(args.house).with_suffix(".png")
    draw_house(house, out, title=house.name)
    print(str(out))
    return 0


def _episode_request(args: argparse.Namespace) -> dict[str, Any]:
    house = args.house
    if args.world == "file":
        if not house:
            raise SystemExit("--world file needs --house H.json")
        house = str(Path(house).resolve())
    if args.world == "gibson" and not house:
        raise SystemExit("--world gibson needs --house NAME (a Gibson scene, e.g. Allensville)")
    return {"world": args.world, "seed": args.seed, "house": house, "episode_index": args.episode_index,
            "max_steps": args.max_steps}


def _stack_env(args: argparse.Namespace) -> dict[str, str]:
    chosen = method(args.method)
    env = {**chosen.env(), "LFG_LOG_LEVEL": os.environ.get("LFG_LOG_LEVEL", "INFO")}
    if getattr(args, "scores_wait_s", None) is not None:
        env.update(scores_wait_env(args.scores_wait_s))
    if getattr(args, "frame_size", None):
        width, height = args.frame_size.lower().split("x")
        env["LFG_SIM_FRAME_WIDTH_PX"], env["LFG_SIM_FRAME_HEIGHT_PX"] = width, height
    return env


def _stack(bus: BusSettings, args: argparse.Namespace):
    """The stack `lfg episode` and `lfg up` start or join, on the configured router."""
    from lab.stack import Stack

    return Stack(robot_id=bus.robot_id, router_endpoint=bus.router_endpoints[0], env=_stack_env(args),
                 log_dir=Path(args.log_dir) if args.log_dir else None)


def _cmd_episode(args: argparse.Namespace) -> int:
    from shared.bus import open_session
    from lab.episode_client import EpisodeRecorder, run_episode
    from lab.stack import services_for

    bus = BusSettings()
    stack = _stack(bus, args)
    try:
        started = stack.ensure(services_for(args.method))
        if started:
            log.info("started", extra={"processes": started})
        session = open_session(bus.router_endpoints, timeout_s=30)
        recorder = EpisodeRecorder(session, bus.robot_id) if args.plot else None
        try:
            wall = time.monotonic()
            _, result, status = run_episode(session, bus.robot_id, timeout_s=args.timeout_s,
                                                **_episode_request(args))
            wall_s = time.monotonic() - wall
            if recorder:
                time.sleep(0.2)  # the last map message may trail the result
                recorder.close()
                recorder.draw(Path(args.plot), title=f"{args.method} {result.house} goal={result.goal_category} "
                                                     f"success={result.success}")
        finally:
            session.close()
    finally:
        stack.stop()
    line = {"method": args.method, "world": args.world, "house": result.house, "episode_id": result.episode_id,
            "goal": result.goal_category, "success": result.success, "spl": round(result.spl, 4),
            "soft_spl": round(result.soft_spl, 4), "dtg_m": round(result.dtg_m, 3), "steps": result.steps,
            "path_length_m": round(result.path_length_m, 3),
            "geodesic_start_m": round(result.geodesic_start_m, 3), "end_reason": result.end_reason,
            "seed": args.seed, "wall_s": round(wall_s, 2), **status}
    print(json.dumps(line), flush=True)
    return 0


def _cmd_up(args: argparse.Namespace) -> int:
    import signal
    import threading

    from lab.stack import services_for

    bus = BusSettings()
    stack = _stack(bus, args)
    services = services_for(args.method)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stack.ensure(services)
        print(f"router: {bus.router_endpoints[0]}", flush=True)
        for service in services:
            print(f"{service:<11} http://{bus.http_host}:{stack.http_ports[service]}  (/healthz /state /metrics)",
                  flush=True)
        print("all services up; Ctrl-C stops them", flush=True)
        while not stop.is_set():
            for name, proc in list(stack.processes.items()):
                if proc.poll() is not None:
                    print(f"{name} exited with code {proc.returncode}", file=sys.stderr, flush=True)
                    return 1
            stop.wait(0.5)
    finally:
        stack.stop()
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from lab.bench import run_bench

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


def _cmd_eval_speed(args: argparse.Namespace) -> int:
    from lab.eval.report import load_results, speed_table

    for folder in args.dirs:
        for line in speed_table(load_results(Path(folder) / "results.jsonl")):
            print(json.dumps({"out": folder, **line}), flush=True)
    return 0


def _cmd_llm_cache(args: argparse.Namespace) -> int:
    """`lfg llm-bias`, `llm-audit` and `llm-affinity`: one JSON line per variant (and set size) of a cache study."""
    from services.llm.cache import position_profile, reasoning_audit
    from lab.labelaffinity import affinity_study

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
    from lab.eval.report import EvalReportError, merge_results, write_report_rows

    sources = [_parse_report_source(spec) for spec in args.sources]
    out = Path(args.out)
    merged = out / "results.jsonl"
    if any(path.resolve() == merged.resolve() for path, _ in sources):
        raise SystemExit(f"lfg eval-report: --out {out} is one of the sources; write the report elsewhere")
    try:
        rows = merge_results(sources)
        out.mkdir(parents=True, exist_ok=True)
        merged.write_text("".join(json.dumps(row) + "\n" for row in rows), encoding="utf-8")
        report = write_report_rows(rows, out, title=args.title)
    except EvalReportError as exc:
        raise SystemExit(f"lfg eval-report: {exc}") from None
    print(json.dumps({"out": str(out), "episodes": report["episodes"],
                      "methods": {m: s["episodes"] for m, s in report["methods"].items()}}), flush=True)
    return 0


def _cmd_eval_pairs(args: argparse.Namespace) -> int:
    from lab.eval.report import EvalReportError, episode_outcomes, merge_results, outcome_spread, outcomes_table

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
    from lab.eval.report import EvalReportError, embed_table, merge_results, plot_worlds, worlds_table

    worlds: dict[str, list[dict]] = {}
    for spec in args.worlds:
        name, sep, folders = spec.partition("=")
        if not (sep and name.strip()):
            raise SystemExit(f"lfg eval-table: {spec!r}: a world is NAME=FOLDER[,FOLDER...], e.g. Gibson=runs/eval/gibson")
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


def _cmd_eval(args: argparse.Namespace) -> int:
    from lab.eval.run import EvalError, episode_jobs, parse_methods, run_eval
    from lab.eval.report import write_report

    out = Path(args.out)
    try:
        methods = parse_methods(args.methods, args.cluster_threshold_m)
        houses = Path(args.houses) if args.houses else None
        if args.world == "gibson" and houses is None:
            houses = Path(os.environ.get("LFG_SIM_GIBSON_DIR", "../shared/data/gibson-semmap"))
        jobs = episode_jobs(args.world, args.episodes, args.seed, houses)
        run_eval(methods, jobs, out, houses_dir=houses, scores_wait_s=args.scores_wait_s, max_steps=args.max_steps,
                 topology=args.topology, plot_episodes=args.plot_episodes, turn=args.turn)
    except EvalError as exc:
        raise SystemExit(f"lfg eval: {exc}") from None
    report = write_report(out / "results.jsonl", out, title=f"LFG-Nav eval: {args.world}, {len(jobs)} episodes")
    print(json.dumps({"out": str(out), "episodes": report["episodes"],
                      "success": {m: round(s["success"]["mean"], 4) for m, s in report["methods"].items()},
                      "spl": {m: round(s["spl"]["mean"], 4) for m, s in report["methods"].items()}}), flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfg", description="LFG-Nav: language-guided frontier exploration")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("router", help="run a local Zenoh router")
    p.add_argument("--listen", default=None, help="endpoint(s), default LFG_ROUTER_LISTEN or tcp/127.0.0.1:7447")
    p.set_defaults(fn=_cmd_router)

    house = sub.add_parser("house", help="generate or draw lfg-house/1 files").add_subparsers(dest="house_cmd",
                                                                                            required=True)
    p = house.add_parser("generate", help="write a procedural house from a seed")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--name", default=None)
    p.add_argument("--episodes", type=int, default=0, help="also write N episodes beside the house")
    p.set_defaults(fn=_cmd_house_generate)
    p = house.add_parser("show", help="draw a house file as a PNG")
    p.add_argument("house")
    p.add_argument("--out", default=None)
    p.set_defaults(fn=_cmd_house_show)

    def episode_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--method", default="fbe", choices=list(METHODS),
                       help="fbe; lfg and its ablations start the LLM service too (LFG_LLM_* settings)")
        p.add_argument("--scores-wait-s", type=float, default=None,
                       help="lockstep: how long a step may wait for the scores of new clusters (default 0)")
        p.add_argument("--world", choices=["procedural", "gibson", "file"], default="procedural")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--house", default=None, help="Gibson scene name or house file path")
        p.add_argument("--frame-size", default=None, help="WIDTHxHEIGHT, default 160x120")
        p.add_argument("--log-dir", default=None, help="write each started process's log here")

    p = sub.add_parser("episode", help="run one episode (starts or joins a stack) and print a JSON line")
    episode_args(p)
    p.add_argument("--episode-index", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--timeout-s", type=float, default=900.0)
    p.add_argument("--plot", default=None, help="draw the robot's final map and trajectory to this PNG")
    p.set_defaults(fn=_cmd_episode)

    p = sub.add_parser("up", help="start the router and every service and keep them running")
    episode_args(p)
    p.set_defaults(fn=_cmd_up)

    p = sub.add_parser("bench", help="steps per second of the whole stack in lockstep mode")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-size", default="160x120")
    p.set_defaults(fn=_cmd_bench)

    p = sub.add_parser("eval-speed", help="episodes per minute per method and topology of finished evals")
    p.add_argument("dirs", nargs="+", help="eval output folders (each with a results.jsonl)")
    p.set_defaults(fn=_cmd_eval_speed)

    p = sub.add_parser("llm-bias", help="mean pos and neg of cached answers by the place a cluster had in the prompt")
    p.add_argument("cache", help="an answer cache (.sqlite) or an eval folder holding llm-cache.sqlite")
    p.add_argument("--max-clusters", type=int, default=6, help="pool larger sets into this size")
    p.set_defaults(fn=_cmd_llm_cache)

    p = sub.add_parser("llm-audit", help="share of cached reasonings naming a cluster not shown or the example's object")
    p.add_argument("cache", help="an answer cache (.sqlite) or an eval folder holding llm-cache.sqlite")
    p.set_defaults(fn=_cmd_llm_cache)

    p = sub.add_parser("llm-affinity", help="cached votes for clusters whose labels share the goal's rooms, "
                                            "raw and at equal place in the prompt")
    p.add_argument("cache", help="an answer cache (.sqlite) or an eval folder holding llm-cache.sqlite")
    p.add_argument("--threshold", type=float, default=0.5,
                   help="a label's recipe affinity to the goal at which its cluster is on the goal's side")
    p.add_argument("--resamples", type=int, default=1000, help="bootstrap draws over answered sets")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(fn=_cmd_llm_cache)

    p = sub.add_parser("eval-report", help="one report from the results of several evals (e.g. a sweep run apart)")
    p.add_argument("sources", nargs="+", metavar="FOLDER[:OLD=NEW,...]",
                   help="eval output folders or results.jsonl files; OLD=NEW renames a method of that source")
    p.add_argument("--out", required=True, help="folder for the merged results.jsonl and the summary files")
    p.add_argument("--title", default="LFG-Nav eval")
    p.set_defaults(fn=_cmd_eval_report)

    p = sub.add_parser("eval-pairs", help="episodes each method won and lost against a baseline, "
                                          "and how many end differently among them all")
    p.add_argument("sources", nargs="+", metavar="FOLDER[:OLD=NEW,...]",
                   help="eval output folders or results.jsonl files, merged as eval-report does")
    p.add_argument("--baseline", default="fbe")
    p.add_argument("--methods", help="comma-separated methods to compare (default: all sharing episodes)")
    p.set_defaults(fn=_cmd_eval_pairs)

    p = sub.add_parser("eval-table", help="one markdown line per method over several worlds (the README's table)")
    p.add_argument("worlds", nargs="+", metavar="NAME=FOLDER[,FOLDER...]",
                   help="a world's name and the eval folders (or results.jsonl files) merged for it")
    p.add_argument("--out", help="also write the table to this file")
    p.add_argument("--into", metavar="MARKDOWN",
                   help="also put it between the record-table markers of this file (the README)")
    p.add_argument("--plot", metavar="PNG", help="also draw the paired Δ success and Δ SPL against FBE per world")
    p.set_defaults(fn=_cmd_eval_table)

    p = sub.add_parser("eval", help="the paper's comparison: methods x episodes, results.jsonl and a report")
    p.add_argument("--methods", default="fbe,lfg,oracle",
                   help=f"comma separated: {', '.join([*METHODS, *ORACLES])}; NAME@Xm runs it at cluster "
                        "threshold X m (e.g. lfg@6m)")
    p.add_argument("--world", choices=["procedural", "gibson", "file"], default="procedural")
    p.add_argument("--houses", default=None, help="gibson: folder of <Scene>.npz; file: folder of house files")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/eval")
    p.add_argument("--topology", choices=["processes", "inproc"], default="processes")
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging("lfg", os.environ.get("LFG_LOG_LEVEL", "WARNING"))
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
