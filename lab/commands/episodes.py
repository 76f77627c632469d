"""`lfg router`, `lfg house`, `lfg episode` and `lfg up`: a router, house files, one episode, the whole stack."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

from lab.commands import Subparsers
from lab.methods import METHODS, method, scores_wait_env
from services.planner.scoring import RULES
from services.sim.worlds import WORLDS
from shared.config import BusSettings, SimSettings
from shared.messages import ROBOT_WORLD

log = logging.getLogger("lfg")


def add_router(sub: Subparsers) -> None:
    p = sub.add_parser("router", help="run a local Zenoh router")
    p.add_argument("--listen", default=None, help="endpoint(s), default LFG_ROUTER_LISTEN or tcp/127.0.0.1:7447")
    p.set_defaults(fn=_cmd_router)


def add_house(sub: Subparsers) -> None:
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


def add_episode(sub: Subparsers) -> None:
    p = sub.add_parser("episode", help="run one episode (starts or joins a stack) and print a JSON line")
    _stack_args(p)
    p.add_argument("--episode-index", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=500)
    p.add_argument("--timeout-s", type=float, default=900.0)
    p.add_argument("--plot", default=None, help="draw the robot's final map and trajectory to this PNG")
    p.add_argument("--console", action="store_true", help="also start the live console and print its URL")
    p.add_argument("--record", action="append", default=[], metavar="PATH",
                   help="write the episode to PATH.rrd (rerun) or PATH.mcap (Foxglove, ros2 bag; lfg replay "
                        "plays it back); may be given twice. Needs pip install .[viz]")
    p.set_defaults(fn=_cmd_episode)


def add_replay(sub: Subparsers) -> None:
    p = sub.add_parser("replay", help="publish an .mcap recording's bus messages again, on their own keys")
    p.add_argument("path")
    p.add_argument("--speed", type=float, default=1.0, help="times as fast as recorded (0: as fast as possible)")
    p.set_defaults(fn=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from lab.recording import read_wire, replay
    from shared.bus import open_session

    bus = BusSettings()
    entries = read_wire(Path(args.path))
    session = open_session(bus.router_endpoints, timeout_s=30, extra_file=bus.zenoh_config_file,
                           credentials=bus.credentials())
    try:
        sent = replay(session, entries, speed=args.speed)
    finally:
        session.close()
    print(json.dumps({"replayed": sent, "path": args.path, "seconds_recorded":
                      round(entries[-1].time_s - entries[0].time_s, 3) if entries else 0.0}), flush=True)
    return 0


def _start_recording(session, robot: str, paths: list[str]):
    """A Recorder when the episode is to be recorded; every path is checked before the episode runs."""
    if not paths:
        return None
    from lab.recording import Recorder, RecordingError

    for path in paths:
        if Path(path).suffix not in (".rrd", ".mcap"):
            raise RecordingError(f"--record {path}: a recording is .rrd (rerun) or .mcap (Foxglove, ros2 bag)")
    return Recorder(session, robot)


def _write_recordings(recorder, paths: list[str]) -> None:
    if recorder is None:
        return
    from lab.recording import write

    time.sleep(0.2)  # the last messages may trail the result
    entries = recorder.stop()
    for path in paths:
        counts = write(entries, Path(path))
        print(f"recorded {len(entries)} bus messages to {path} ({sum(counts.values())} entries)", file=sys.stderr,
              flush=True)


def add_up(sub: Subparsers) -> None:
    p = sub.add_parser("up", help="start the router and every service and keep them running")
    _stack_args(p)
    p.set_defaults(fn=_cmd_up)


def _stack_args(p: argparse.ArgumentParser) -> None:
    """What `lfg episode` and `lfg up` share: the method, the world and the stack's settings."""
    p.add_argument("--method", default="fbe", choices=list(METHODS),
                   help="fbe; lfg and its ablations start the LLM service too (LFG_LLM_* settings)")
    p.add_argument("--scores-wait-s", type=float, default=None,
                   help="lockstep: how long a step may wait for the scores of new clusters (default 0)")
    p.add_argument("--rule", choices=list(RULES), default=None,
                   help="how the planner turns scores into h(f) (default LFG_PLANNER_RULE, paper)")
    p.add_argument("--world", choices=[*WORLDS, ROBOT_WORLD], default="procedural",
                   help=f"a simulated world, or {ROBOT_WORLD!r}: a real robot through services/ros2 (docs/robot.md)")
    p.add_argument("--goal", default=None, help=f"--world {ROBOT_WORLD}: what to look for (e.g. chair)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--house", default=None, help="Gibson scene name or house file path")
    p.add_argument("--frame-size", default=None, help="WIDTHxHEIGHT, default 160x120")
    p.add_argument("--log-dir", default=None, help="write each started process's log here")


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
    if (args.world == ROBOT_WORLD) != bool(args.goal):
        raise SystemExit(f"--goal goes with --world {ROBOT_WORLD}, and only with it (the sim picks its own goals)")
    request = {"world": args.world, "seed": args.seed, "house": house, "episode_index": args.episode_index,
               "max_steps": args.max_steps}
    return request | ({"goal_category": args.goal} if args.goal else {})


def _stack_env(args: argparse.Namespace) -> dict[str, str]:
    chosen = method(args.method)
    env = {**chosen.env(), "LFG_LOG_LEVEL": os.environ.get("LFG_LOG_LEVEL", "INFO")}
    if getattr(args, "scores_wait_s", None) is not None:
        env.update(scores_wait_env(args.scores_wait_s))
    if getattr(args, "rule", None):
        env["LFG_PLANNER_RULE"] = args.rule
    if getattr(args, "world", None) == "file" and getattr(args, "house", None):  # the sim opens houses only there
        env["LFG_SIM_HOUSE_DIRS"] = str(Path(args.house).resolve().parent)
    if getattr(args, "frame_size", None):
        width, height = args.frame_size.lower().split("x")
        env["LFG_SIM_FRAME_WIDTH_PX"], env["LFG_SIM_FRAME_HEIGHT_PX"] = width, height
    return env


def _stack(bus: BusSettings, args: argparse.Namespace):
    """The stack `lfg episode` and `lfg up` start or join, on the configured router."""
    from lab.stack import Stack

    return Stack(robot_id=bus.robot_id, router_endpoint=bus.router_endpoints[0], env=_stack_env(args),
                 log_dir=Path(args.log_dir) if args.log_dir else None)


def _console_url(bus: BusSettings, stack) -> str:
    return f"http://{bus.http_host}:{stack.http_ports['console']}/?robot={bus.robot_id}"


def _scores_in_use(stack) -> dict[str, tuple[float, float]]:
    """The planner's scores per cluster key as it used them (the LLM's, its own embedding's, or both blended)."""
    import httpx

    try:
        listing = httpx.get(f"http://127.0.0.1:{stack.http_ports['planner']}/scores", timeout=5).json()
    except (httpx.HTTPError, ValueError):
        return {}
    return {row["key"]: (row["pos"], row["neg"]) for row in listing.get("clusters", [])}


def _rounded(value: float | None, digits: int) -> float | None:
    return None if value is None else round(value, digits)  # a real robot's result has no verdict


def _cmd_episode(args: argparse.Namespace) -> int:
    from lab.episode_client import EpisodeRecorder, run_episode
    from lab.stack import CONSOLE, services_for
    from shared.bus import open_session

    bus = BusSettings()
    stack = _stack(bus, args)
    try:
        services = services_for(args.method, on_robot=args.world == ROBOT_WORLD)
        started = stack.ensure(services + ((CONSOLE,) if args.console else ()))
        if args.console:
            print(f"console: {_console_url(bus, stack)}", file=sys.stderr, flush=True)
        if started:
            log.info("started", extra={"processes": started})
        session = open_session(bus.router_endpoints, timeout_s=30, extra_file=bus.zenoh_config_file,
                               credentials=bus.credentials())
        recorder = EpisodeRecorder(session, bus.robot_id) if args.plot else None
        recording = _start_recording(session, bus.robot_id, args.record)
        try:
            wall = time.monotonic()
            _, result, status = run_episode(session, bus.robot_id, timeout_s=args.timeout_s,
                                            **_episode_request(args))
            wall_s = time.monotonic() - wall
            _write_recordings(recording, args.record)
            if recorder:
                time.sleep(0.2)  # the last map message may trail the result
                recorder.close()
                recorder.scores.update(_scores_in_use(stack))
                recorder.draw(Path(args.plot), title=f"{args.method} {result.house} goal={result.goal_category} "
                                                     f"success={result.success}")
        finally:
            session.close()
    finally:
        stack.stop()
    line = {"method": args.method, "world": args.world, "house": result.house, "episode_id": result.episode_id,
            "goal": result.goal_category, "success": result.success, "spl": _rounded(result.spl, 4),
            "soft_spl": _rounded(result.soft_spl, 4), "dtg_m": _rounded(result.dtg_m, 3), "steps": result.steps,
            "path_length_m": round(result.path_length_m, 3),
            "geodesic_start_m": _rounded(result.geodesic_start_m, 3), "end_reason": result.end_reason,
            "seed": args.seed, "wall_s": round(wall_s, 2), **status}
    print(json.dumps(line), flush=True)
    return 0


def _cmd_up(args: argparse.Namespace) -> int:
    import signal
    import threading

    from lab.stack import CONSOLE, services_for

    bus = BusSettings()
    stack = _stack(bus, args)
    services = services_for(args.method, on_robot=args.world == ROBOT_WORLD) + (CONSOLE,)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stack.ensure(services)
        print(f"router: {bus.router_endpoints[0]}", flush=True)
        for service in services:
            print(f"{service:<11} http://{bus.http_host}:{stack.http_ports[service]}  (/healthz /state /metrics)",
                  flush=True)
        print(f"console: {_console_url(bus, stack)}", flush=True)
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
