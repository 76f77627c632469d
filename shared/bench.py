"""`lfg bench`: steps per second of the whole stack in lockstep mode, across processes."""

from __future__ import annotations

import sys
import time
from typing import Any

import httpx
from tqdm import tqdm

from shared.bus import open_session
from shared.episode_client import run_episode
from shared.stack import Stack


def _state(stack: Stack, service: str) -> dict[str, Any]:
    return httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/state", timeout=5).json()


def run_bench(episodes: int = 3, seed: int = 0, frame_size: str = "160x120", max_steps: int = 500) -> dict[str, Any]:
    """Run `episodes` FBE episodes on generated houses on a fresh stack and time them."""
    width, height = frame_size.lower().split("x")
    stack = Stack.on_free_ports("bench", env={"LFG_SIM_FRAME_WIDTH_PX": width, "LFG_SIM_FRAME_HEIGHT_PX": height,
                                             "LFG_LOG_LEVEL": "WARNING"})
    total_steps = 0
    total_s = 0.0
    per_episode = []
    with stack:
        stack.ensure()
        session = open_session([stack.router_endpoint], timeout_s=30)
        try:
            for i in tqdm(range(episodes), desc="bench episodes", file=sys.stderr):
                started = time.perf_counter()
                _, result, _ = run_episode(session, stack.robot_id, world="procedural", seed=seed + i,
                                           max_steps=max_steps)
                elapsed = time.perf_counter() - started
                total_steps += result.steps
                total_s += elapsed
                per_episode.append({"house": result.house, "steps": result.steps, "wall_s": round(elapsed, 3),
                                    "success": result.success})
            sim, perception = _state(stack, "sim"), _state(stack, "perception")
            mapping, planner = _state(stack, "mapping"), _state(stack, "planner")
        finally:
            session.close()
    stages = {"sim_render_ms": sim["render_ms_mean"], "perception_detect_ms": perception["detect_ms_mean"],
              **{f"mapping_{k}_ms": v for k, v in mapping["stage_ms_mean"].items()},
              "planner_decision_ms": planner["decision_ms"]["mean"],
              "planner_decision_p99_ms": planner["decision_ms"]["p99"]}
    steps_per_s = total_steps / total_s if total_s else 0.0
    for name, value in stages.items():
        print(f"{name:<28}{value:8.3f}", file=sys.stderr)
    print(f"{'whole step (wall)':<28}{1000 / steps_per_s if steps_per_s else 0:8.3f}", file=sys.stderr)
    return {"bench": "lockstep_processes", "frame_size": frame_size, "episodes": episodes, "steps": total_steps,
            "wall_s": round(total_s, 3), "steps_per_s": round(steps_per_s, 2), "stage_ms": stages,
            "per_episode": per_episode}
