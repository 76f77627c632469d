"""`lfg eval`: the paper's comparison (tables 1 and 2) run through the real services over Zenoh.

Episodes are run method by method on one stack per method (the method decides the planner policy,
the LLM variant and the cluster threshold, which are start-up settings). Every finished episode is
appended to OUT/results.jsonl at once; a rerun with the same OUT skips what is done, so a crash or
Ctrl-C costs at most the episode in flight. The report (summary.json, summary.md, plots) is written
at the end from results.jsonl alone.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from tqdm import tqdm

from lab.episode_client import EpisodeRecorder, run_episode
from lab.methods import METHODS, ORACLE, ORACLES, method, scores_wait_env
from lab.stack import REPO_ROOT, ROBOT_SERVICES, Stack, services_for
from services.sim.worlds import (
    WorldKind,
    WorldRequestError,
    load_world,
    seeded,
    world_kind,
)
from shared.bus import open_session
from shared.config import SimSettings
from shared.geometry import CameraModel

log = logging.getLogger(__name__)

_THRESHOLD = re.compile(r"^(?P<name>[a-z-]+)@(?P<metres>\d+(\.\d+)?)m$")


@functools.lru_cache(maxsize=1)
def code_version() -> str | None:
    """The commit episodes run on, "+changes" when the code differs from it: results that pile up over
    weeks must show which code made them. None outside a git checkout (an installed image)."""
    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10)

    try:
        head = git("rev-parse", "--short=12", "HEAD")
        if head.returncode != 0:
            return None
        # the code only: appending to a committed results.jsonl must not mark the next rows as changed code
        changed = git("status", "--porcelain", "--", "services", "shared", "pyproject.toml").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+changes" if changed else "")


class EvalError(ValueError):
    """Arguments that cannot make an evaluation (unknown method, no houses)."""


@dataclass(frozen=True)
class EvalMethod:
    """A method of the comparison, possibly at its own cluster threshold ("lfg@3m")."""

    label: str
    name: str
    cluster_threshold_m: float | None

    @property
    def scored(self) -> bool:
        """Whether cluster scores go over the bus (an LLM, embedding or random scorer, or the oracle)."""
        return self.name in ORACLES or method(self.name).variant is not None

    @property
    def services(self) -> tuple[str, ...]:
        return ROBOT_SERVICES if self.name in ORACLES else services_for(self.name)

    def env(self) -> dict[str, str]:
        chosen = None if self.name in ORACLES else method(self.name)
        env = chosen.env() if chosen else {"LFG_PLANNER_POLICY": "lfg"}
        if chosen and chosen.local_embedding:
            # hybrid is measured as it runs on the robot: it acts on its embedding scores and never waits for the LLM
            env["LFG_PLANNER_SCORES_WAIT_S"] = "0"
        if self.cluster_threshold_m is not None:
            env["LFG_MAPPING_CLUSTER_THRESHOLD_M"] = str(self.cluster_threshold_m)
        return env


def parse_methods(spec: str, cluster_threshold_m: float | None = None) -> list[EvalMethod]:
    methods = []
    for label in (part.strip() for part in spec.split(",")):
        if not label:
            continue
        match = _THRESHOLD.match(label)
        name, threshold = (match["name"], float(match["metres"])) if match else (label, cluster_threshold_m)
        if name not in ORACLES and name not in METHODS:
            raise EvalError(f"unknown method {name!r}; known: {', '.join([*METHODS, *ORACLES])}")
        methods.append(EvalMethod(label, name, threshold))
    if not methods:
        raise EvalError("no methods given")
    return methods


@dataclass(frozen=True)
class EpisodeJob:
    """One episode of the evaluation, identified independently of the method that runs it."""

    world: str
    house: str | None  # Gibson scene name or house file path; None for generated houses
    seed: int
    episode_index: int

    @property
    def key(self) -> str:
        return f"{self.world}|{Path(self.house).name if self.house else ''}|{self.seed}|{self.episode_index}"


def episode_jobs(world: str, episodes: int, seed: int, houses_dir: Path | None) -> list[EpisodeJob]:
    """The first `episodes` episodes in a stable order spread over the houses (round-robin)."""
    kind = _world_kind(world)
    if kind.houses is None:
        return [EpisodeJob(world, None, seed + i, 0) for i in range(episodes)]
    if houses_dir is None or not houses_dir.is_dir():
        raise EvalError(f"--world {world} needs --houses DIR (got {houses_dir})")
    houses = kind.houses(houses_dir)
    if not houses:
        raise EvalError(f"no {kind.house_files} files in {houses_dir}")
    return [EpisodeJob(world, houses[i % len(houses)], seed, i // len(houses)) for i in range(episodes)]


def _world_kind(world: str) -> WorldKind:
    try:
        return world_kind(world)
    except WorldRequestError as exc:
        raise EvalError(str(exc)) from None


class ResultsLog:
    """OUT/results.jsonl: one line per finished episode, flushed at once; what is there is done."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.done: set[tuple[str, str]] = set()
        self.rows: list[dict[str, Any]] = []
        if path.is_file():
            text = path.read_text()
            if text and not text.endswith("\n"):
                # a crash in the middle of a write: drop the torn line, that episode runs again
                log.warning("dropping a torn last line of results", extra={"path": str(path)})
                text = text[:text.rfind("\n") + 1]
                path.write_text(text)
            for number, line in enumerate(text.splitlines(), start=1):
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    log.warning("skipping a torn line of results", extra={"line": number})
                    continue
                self.rows.append(row)
                self.done.add((row["method"], row["job"]))

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as out:
            out.write(json.dumps(row) + "\n")
            out.flush()
        self.rows.append(row)
        self.done.add((row["method"], row["job"]))


def _iter_pending(methods: list[EvalMethod], jobs: list[EpisodeJob], results: ResultsLog, turn: int | None = None
                  ) -> Iterator[tuple[EvalMethod, list[EpisodeJob]]]:
    """What is left to run, method after method; with a turn, every method's next `turn` episodes in turn,
    so that in a run of days the last method has as many episodes as the first when it stops."""
    size = turn or len(jobs) or 1
    for start in range(0, len(jobs), size):
        for m in methods:
            pending = [job for job in jobs[start:start + size] if (m.label, job.key) not in results.done]
            if pending:
                yield m, pending


def run_eval(methods: list[EvalMethod], jobs: list[EpisodeJob], out_dir: Path, *, houses_dir: Path | None = None,
             scores_wait_s: float = 10.0, max_steps: int = 500, extra_env: dict[str, str] | None = None,
             episode_timeout_s: float = 3600.0, topology: str = "processes", plot_episodes: int = 3,
             turn: int | None = None) -> ResultsLog:
    """Run every (method, episode) not yet in OUT/results.jsonl, one stack per method and turn."""
    if turn is not None and turn < 1:
        raise EvalError(f"--turn is a number of episodes, at least 1, not {turn}")  # checked before any stack starts
    results = ResultsLog(out_dir / "results.jsonl")
    total = len(methods) * len(jobs)
    progress = tqdm(total=total, initial=sum(1 for m in methods for j in jobs if (m.label, j.key) in results.done),
                    desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True)
    try:
        for m, pending in _iter_pending(methods, jobs, results, turn):
            # a request to the embedded model may queue behind others on 2 shared cores: a 30 s HTTP timeout
            # would fail it, leave clusters unscored and make the episode depend on timing
            env = {"LFG_LOG_LEVEL": "WARNING", **scores_wait_env(scores_wait_s),
                   "LFG_LLM_TIMEOUT_S": os.environ.get("LFG_LLM_TIMEOUT_S", str(max(30.0, scores_wait_s))),
                   "LFG_LLM_CACHE_PATH": str((out_dir / "llm-cache.sqlite").resolve()), **(extra_env or {}),
                   **m.env()}
            if houses_dir is not None and jobs[0].world == "gibson":
                env["LFG_SIM_GIBSON_DIR"] = str(houses_dir.resolve())
            _run_method(m, pending, env, results, progress, houses_dir, max_steps, episode_timeout_s, out_dir,
                        topology, plot_jobs={j.key for j in jobs[:plot_episodes]})
    finally:
        progress.close()
    return results


def _run_method(m: EvalMethod, pending: list[EpisodeJob], env: dict[str, str], results: ResultsLog,
                progress: tqdm, houses_dir: Path | None, max_steps: int, episode_timeout_s: float,
                out_dir: Path, topology: str, plot_jobs: set[str]) -> None:
    robot = f"eval-{re.sub(r'[^a-z0-9-]', '-', m.label)}"
    if topology == "inproc":
        from lab.inproc import InprocStack

        stack = InprocStack(robot, env)
    else:
        stack = Stack.on_free_ports(robot, env=env, log_dir=out_dir / "logs" / m.label.replace("@", "-at-"))
    with stack:
        stack.ensure(m.services, timeout_s=120)
        session = open_session([stack.router_endpoint], timeout_s=30)
        oracle = audit = None
        camera = _sim_camera(env)  # the truth counts the goal instances the sim's camera can see
        try:
            if m.name in ORACLES:
                from lab.oracle import OracleScorer

                oracle = OracleScorer(session, stack.robot_id, negatives=m.name == ORACLE, camera=camera)
            if m.scored:
                from lab.oracle import ScoreAudit

                audit = ScoreAudit(session, stack.robot_id, camera=camera)
            for job in pending:
                if oracle is not None:
                    oracle.prepare(_world_of(job, houses_dir))
                recorder = EpisodeRecorder(session, stack.robot_id) if job.key in plot_jobs else None
                wall = time.monotonic()
                _, result, status = run_episode(session, stack.robot_id, timeout_s=episode_timeout_s,
                                                world=job.world, seed=job.seed, house=job.house,
                                                episode_index=job.episode_index, max_steps=max_steps)
                if recorder is not None:
                    from lab.oracle import goal_points

                    time.sleep(0.2)  # the last map message may trail the result
                    recorder.close()
                    name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{m.label}-{result.house}-{job.episode_index}-s{job.seed}")
                    recorder.draw(out_dir / "trajectories" / f"{name}.png",
                                  title=f"{m.label} {result.house} goal={result.goal_category} "
                                        f"success={result.success} spl={result.spl:.2f}",
                                  goal_xy=goal_points(_world_of(job, houses_dir), result.goal_category, camera))
                audited = (audit.take(_world_of(job, houses_dir), result.episode_id, result.goal_category)
                           if audit is not None else None)
                row = {"method": m.label, "job": job.key, "world": job.world, "house": result.house,
                       "episode_id": result.episode_id, "episode_index": job.episode_index,
                       "goal": result.goal_category, "success": result.success, "spl": result.spl,
                       "soft_spl": result.soft_spl, "dtg_m": result.dtg_m, "steps": result.steps,
                       "path_length_m": result.path_length_m, "geodesic_start_m": result.geodesic_start_m,
                       "end_reason": result.end_reason, "llm_requests": status.get("llm_requests", 0),
                       "llm_tokens": status.get("llm_tokens", 0), "llm_cache_hits": status.get("llm_cache_hits", 0),
                       "turn_backs": status.get("turn_backs"),  # None: the planner's status never came
                       "timed_out_steps": status.get("timed_out_steps"),  # > 0: timing shaped the episode
                       "timed_out_by": status.get("timed_out_by"),  # which inputs were given up on, in steps
                       "wall_s": round(time.monotonic() - wall, 3), "seed": job.seed, "topology": topology,
                       "cluster_threshold_m": m.cluster_threshold_m, "code_version": code_version(),
                       "score_audit": audited}  # [truth, pos, neg] per scored cluster; None: nothing scores
                results.append(row)
                progress.update(1)
                progress.set_postfix_str(_running_success(results.rows))
        finally:
            for listener in (oracle, audit):
                if listener is not None:
                    listener.close()
            session.close()


def _sim_camera(env: dict[str, str]) -> CameraModel:
    """The camera of the sim the stack runs: its LFG_SIM_* settings from `env` over this process's."""
    overrides = {k.removeprefix("LFG_SIM_").lower(): v for k, v in env.items() if k.startswith("LFG_SIM_")}
    return SimSettings(**overrides).camera()


def _world_of(job: EpisodeJob, houses_dir: Path | None):
    # a Gibson or file world serves many episodes (round-robin): load it once, not once per episode
    return _load_world_cached(job.world, job.house, job.seed if seeded(job.world) else 0,
                              houses_dir or Path("."))


@functools.lru_cache(maxsize=32)
def _load_world_cached(world: str, house: str | None, seed: int, houses_dir: Path):
    return load_world(world, house, seed, houses_dir).world


def _running_success(rows: list[dict[str, Any]]) -> str:
    by_method: dict[str, list[bool]] = {}
    for row in rows:
        by_method.setdefault(row["method"], []).append(bool(row["success"]))
    return " ".join(f"{name} {100 * sum(v) / len(v):.0f}%" for name, v in by_method.items())
