"""`lfg bench`: steps per second of the whole stack in lockstep mode, across processes."""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import httpx
from tqdm import tqdm

from lab.episode_client import run_episode
from lab.stack import ALL_SERVICES, Stack
from shared.bus import open_session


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


# ---------------------------------------------------------------------------------------------- LLM


SCRIPTED_REPLIES = {
    # names cluster 1 to both prompts: scores that steer the robot
    "first": "Reasoning: scripted benchmark reply.\nAnswer: 1",
    # names nothing: every cluster scored 0, so the robot's path is FBE's whatever the delay, and the
    # two runs time the same decisions
    "blank": "Reasoning: scripted benchmark reply.\nAnswer:",
}


def run_llm_latency_bench(delays_s: tuple[float, ...] = (0.0, 3.0), episodes: int = 3, seed: int = 0,
                          max_steps: int = 300, reply: str = "first") -> dict[str, Any]:
    """Planner decision latency in realtime mode with an LLM answering at once versus slowly.

    The LLM is the scripted OpenAI-compatible server of `lab.scripted_llm` (a real HTTP server)
    delaying each request by `delay_s`; the planner must not notice, since it never waits for scores
    in realtime mode.
    """
    from lab.scripted_llm import Script, ScriptedLLMServer

    report: dict[str, Any] = {"bench": "llm_latency_realtime", "episodes": episodes, "reply": reply, "runs": []}
    for delay_s in delays_s:
        with ScriptedLLMServer(Script(delay_s=delay_s, reply=SCRIPTED_REPLIES[reply])) as server:
            stack = Stack.on_free_ports("benchllm", env={
                "LFG_SIM_MODE": "realtime", "LFG_PLANNER_POLICY": "lfg", "LFG_LLM_VARIANT": "lfg",
                "LFG_LLM_BACKEND": "openai", "LFG_LLM_BASE_URL": server.base_url, "LFG_LLM_MODEL": "scripted",
                "LFG_LLM_CACHE_PATH": "", "LFG_LLM_TIMEOUT_S": str(delay_s + 10), "LFG_LOG_LEVEL": "WARNING"})
            with stack:
                stack.ensure(ALL_SERVICES)
                session = open_session([stack.router_endpoint], timeout_s=30)
                steps = 0
                try:
                    for i in tqdm(range(episodes), desc=f"llm delay {delay_s:g} s", file=sys.stderr):
                        _, result, _ = run_episode(session, stack.robot_id, world="procedural", seed=seed + i,
                                                   max_steps=max_steps)
                        steps += result.steps
                    planner, llm = _state(stack, "planner"), _state(stack, "llm")
                finally:
                    session.close()
        report["runs"].append({"llm_delay_s": delay_s, "steps": steps,
                               "decision_ms_p50": planner["decision_ms"]["p50"],
                               "decision_ms_p99": planner["decision_ms"]["p99"],
                               "decisions": planner["decision_ms"]["count"],
                               "llm_requests": server.request_count,
                               "score_sets_published": llm["totals"].get("published", 0)})
    return report


def _house_cluster_sets(houses: int, seed: int, threshold_m: float) -> list[tuple[str, list]]:
    """Cluster sets a robot could see: each generated house's objects, clustered, per goal category."""
    from services.mapping.clusters import cluster_instances
    from services.mapping.instances import ObjectInstance
    from services.sim.episodes import GOAL_CATEGORIES
    from services.sim.generator import generate_house
    from shared.messages import ClusterInfo

    sets = []
    for h in range(houses):
        house = generate_house(seed + h)
        present = sorted(house.categories() & set(GOAL_CATEGORIES))
        goal = present[h % len(present)] if present else GOAL_CATEGORIES[0]
        instances = [ObjectInstance(id=i, label=o.category, x_m=o.center[0], y_m=o.center[1], sightings=1,
                                   last_seen_step=0, max_confidence=1.0)
                     for i, o in enumerate(house.objects) if o.category != goal]
        clusters = cluster_instances(instances, threshold_m)
        infos = [ClusterInfo(id=c.id, key=c.key, labels=list(c.labels), center_x_m=c.center_xy[0],
                             center_y_m=c.center_xy[1], instance_count=len(c.instance_ids)) for c in clusters]
        sets.append((goal, infos))
    return sets


def run_llm_cost_bench(variants: tuple[str, ...], sets: int = 4, seed: int = 0, n_samples: int = 10,
                       threshold_m: float = 3.0) -> dict[str, Any]:
    """Requests, tokens and seconds per cluster set for each scoring variant, with the embedded model
    (the embedding variant: its sentence-embedding model, first with an empty vector cache, then warm)."""
    import asyncio

    from services.llm.backends import OpenAIChatClient
    from services.llm.embedded import EmbeddedLlamaServer
    from services.llm.prompts import describe_clusters
    from services.llm.scorer import ClusterScorer
    from services.llm.scorers import scorer_row
    from services.llm.scorers.base import SamplingSettings
    from services.llm.settings import LlmSettings
    from shared.embedding import EmbeddingScorer

    # The server and sampling follow LFG_LLM_* as the llm service would (slots, threads, prompt cache, reply length).
    s = LlmSettings()
    cluster_sets = [(goal, describe_clusters(infos)) for goal, infos in _house_cluster_sets(sets, seed, threshold_m)]
    rows = []
    with EmbeddedLlamaServer(s.gguf_path, n_parallel=s.embedded_parallel, ctx_per_slot=s.embedded_ctx_per_slot,
                             n_threads=s.embedded_threads, cache_prompt=s.embedded_cache_prompt) as server:
        for variant in variants:
            async def one_variant() -> list[dict[str, Any]]:
                client = OpenAIChatClient(server.base_url, server.model_name, timeout_s=120, concurrency=s.concurrency)
                replies: dict[str, int] = {}
                embedder = EmbeddingScorer() if scorer_row(variant).needs == "embedding" else None
                sampling = SamplingSettings(n_samples=n_samples, temperature=s.temperature, max_tokens=s.max_tokens,
                                            seed=s.seed, samples_per_request=s.request_samples())
                scorer = ClusterScorer(variant, client, server.model_name, sampling,
                                       count_reply=lambda st: replies.__setitem__(st, replies.get(st, 0) + 1),
                                       embedder=embedder)
                out = []
                try:
                    for goal, clusters in cluster_sets:
                        result = await scorer.compute(goal, clusters)
                        out.append({"clusters": len(clusters), "requests": result.requests, "tokens": result.tokens,
                                    "prompt_tokens": result.prompt_tokens, "seconds": result.latency_s,
                                    "scored": len(result.scored())})
                    warm = [(await scorer.compute(goal, clusters)).latency_s for goal, clusters in cluster_sets] \
                        if embedder is not None else []
                finally:
                    await client.aclose()
                out.append({"replies": replies, "warm": warm})
                return out

            per_set = asyncio.run(one_variant())
            extra = per_set.pop()
            replies = extra["replies"]
            n = len(per_set)
            rows.append({"variant": variant, "sets": n,
                         "clusters_per_set": round(sum(r["clusters"] for r in per_set) / n, 2),
                         "requests_per_set": round(sum(r["requests"] for r in per_set) / n, 2),
                         "tokens_per_set": round(sum(r["tokens"] for r in per_set) / n, 1),
                         "prompt_tokens_per_set": round(sum(r["prompt_tokens"] for r in per_set) / n, 1),
                         "seconds_per_set": round(sum(r["seconds"] for r in per_set) / n, 3),
                         "scored_fraction": round(sum(r["scored"] for r in per_set)
                                                  / max(1, sum(r["clusters"] for r in per_set)), 3),
                         "reply_status": replies})
            if extra["warm"]:  # the same sets again: every label vector comes from the cache
                rows[-1]["warm_seconds_per_set"] = round(sum(extra["warm"]) / n, 4)
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return {"bench": "llm_cost_embedded", "model": server.model_name, "n_samples": n_samples,
            "threshold_m": threshold_m, "slots": s.embedded_parallel, "concurrency": s.concurrency,
            "cache_prompt": s.embedded_cache_prompt, "max_tokens": s.max_tokens, "variants": rows}


def run_detector_bench(sizes: list[tuple[int, int]], frames: int = 20, threads: int = 2) -> list[dict[str, Any]]:
    """The ssd detector's time per frame at each size, on scikit-image's photographs resized to it (the network
    itself always sees 300 x 300; resizing and locating boxes scale with the frame)."""
    import cv2
    import numpy as np
    from skimage import data

    from services.perception.detection import FrameView
    from services.perception.ssd import SsdMobileNetDetector
    from shared.geometry import CameraModel, Pose2D

    detector = SsdMobileNetDetector(threads=threads)
    photos = [data.astronaut(), data.chelsea(), data.coffee()]
    lines = []
    for width, height in sizes:
        camera = CameraModel(width_px=width, height_px=height, min_depth_m=0.3, max_depth_m=10.0)
        views = [FrameView(np.ascontiguousarray(cv2.resize(p, (width, height))), np.full((height, width), 2.0,
                           np.float32), Pose2D(0.0, 0.0, 0.0), camera, 0) for p in photos]
        detector.detect(views[0])  # the first call sets the network up
        times = []
        for k in tqdm(range(frames), desc=f"ssd {width}x{height}", file=sys.stderr):
            started = time.perf_counter()
            detector.detect(views[k % len(views)])
            times.append(time.perf_counter() - started)
        ms = 1000 * np.array(times)
        lines.append({"detector": "ssd", "size": f"{width}x{height}", "threads": threads, "frames": frames,
                      "ms_median": round(float(np.median(ms)), 1), "ms_p90": round(float(np.percentile(ms, 90)), 1)})
    return lines


def _watch(url: str, stop: Any, received: list[int]) -> None:
    """A page on the console: reads its server-sent events until stopped, counting them."""
    try:
        with httpx.stream("GET", url, timeout=None) as response:
            for line in response.iter_lines():
                if line.startswith("data:"):
                    received.append(len(line))
                if stop.is_set():
                    return
    except httpx.HTTPError:
        return  # the console was stopped under it


def _stop_console(stack: Stack, session: Any) -> None:
    from lab.stack import CONSOLE, alive_services

    process = stack.processes.pop(CONSOLE)
    process.terminate()
    process.wait(timeout=30)
    deadline = time.monotonic() + 10
    while CONSOLE in alive_services(session, stack.robot_id) and time.monotonic() < deadline:
        time.sleep(0.1)


def run_console_bench(episodes: int = 3, seed: int = 0, max_steps: int = 500) -> dict[str, Any]:
    """Steps per second of FBE episodes with and without the console attached (running, with a page reading its
    events). The same seeds run both ways, in alternating order, on one stack."""
    import threading

    from lab.stack import CONSOLE

    stack = Stack.on_free_ports("bench-console", env={"LFG_LOG_LEVEL": "WARNING"})
    timed: dict[bool, list[tuple[int, float]]] = {False: [], True: []}
    events: list[int] = []
    with stack:
        stack.ensure()
        session = open_session([stack.router_endpoint], timeout_s=30)
        try:
            for i in tqdm(range(episodes), desc="console bench", file=sys.stderr):
                for attached in ((False, True) if i % 2 == 0 else (True, False)):
                    stop = threading.Event()
                    if attached:
                        stack.start_service(CONSOLE)
                        stack.wait_alive(session, (CONSOLE,), timeout_s=60)
                        url = f"http://127.0.0.1:{stack.http_ports[CONSOLE]}/events?robot={stack.robot_id}"
                        threading.Thread(target=_watch, args=(url, stop, events), daemon=True).start()
                    started = time.perf_counter()
                    _, result, _ = run_episode(session, stack.robot_id, world="procedural", seed=seed + i,
                                               max_steps=max_steps)
                    timed[attached].append((result.steps, time.perf_counter() - started))
                    stop.set()
                    if attached:
                        _stop_console(stack, session)
        finally:
            session.close()
    rate = {attached: sum(s for s, _ in runs) / sum(t for _, t in runs) for attached, runs in timed.items()}
    return {"bench": "console_cost", "episodes": episodes, "steps": sum(s for s, _ in timed[False]),
            "steps_per_s_without": round(rate[False], 2), "steps_per_s_with": round(rate[True], 2),
            "ratio": round(rate[True] / rate[False], 3), "events_received": len(events)}
