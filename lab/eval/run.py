"""`lfg eval`: the paper's comparison (tables 1 and 2) run through the real services over Zenoh.

Episodes are run method by method on one stack per method (the method decides the planner policy,
the LLM variant and the cluster threshold, which are start-up settings). Every finished episode is
appended to OUT/results.jsonl at once; a rerun with the same OUT skips what is done, so a crash or
Ctrl-C costs at most the episode in flight. The report (summary.json, summary.md, plots) is written
at the end from results.jsonl alone.
"""

from __future__ import annotations

import fcntl
import functools
import logging
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lab.episode_client import EpisodeRecorder, EpisodeRefused, run_episode
from lab.eval.jobs import EpisodeJob, EvalError, EvalMethod, ResultsLog, code_version, pending_turns
from lab.methods import ORACLE_METHODS, ORACLES, scores_wait_env
from lab.stack import Stack
from services.sim.worlds import (
    load_world,
    seeded,
)
from shared.bus import open_session
from shared.config import SimSettings
from shared.geometry import CameraModel
from shared.messages import EpisodeResult

log = logging.getLogger(__name__)

def run_eval(methods: list[EvalMethod], jobs: list[EpisodeJob], out_dir: Path, *, houses_dir: Path | None = None,
             scores_wait_s: float = 10.0, max_steps: int = 500, extra_env: dict[str, str] | None = None,
             episode_timeout_s: float = 3600.0, topology: str = "processes", plot_episodes: int = 3,
             turn: int | None = None, cluster: str | None = None) -> ResultsLog:
    """Run every (method, episode) not yet in OUT/results.jsonl, one stack per method and turn; with `cluster`
    (a Dask scheduler's address) on that cluster's workers instead (lab/eval/cluster.py, no trajectory plots)."""
    if turn is not None and turn < 1:
        raise EvalError(f"--turn is a number of episodes, at least 1, not {turn}")  # checked before any stack starts
    out_dir.mkdir(parents=True, exist_ok=True)
    lock = (out_dir / "results.lock").open("w")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        lock.close()
        raise EvalError(f"another lfg eval is writing {out_dir}: two would run the same jobs twice") from None
    try:
        if cluster is not None:
            from lab.eval.cluster import run_on_cluster

            return run_on_cluster(cluster, methods, jobs, out_dir, houses_dir, scores_wait_s, max_steps, extra_env,
                                  episode_timeout_s, topology, turn)
        return _run_locked(methods, jobs, out_dir, houses_dir, scores_wait_s, max_steps, extra_env,
                           episode_timeout_s, topology, plot_episodes, turn)
    finally:
        lock.close()  # and with it the lock


def _run_locked(methods: list[EvalMethod], jobs: list[EpisodeJob], out_dir: Path, houses_dir: Path | None,
                scores_wait_s: float, max_steps: int, extra_env: dict[str, str] | None, episode_timeout_s: float,
                topology: str, plot_episodes: int, turn: int | None) -> ResultsLog:
    results = ResultsLog(out_dir / "results.jsonl")
    total = len(methods) * len(jobs)
    progress = tqdm(total=total, initial=sum(1 for m in methods for j in jobs if (m.label, j.key) in results.done),
                    desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True)
    plot_jobs = {j.key for j in jobs[:plot_episodes]}
    try:
        for m, pending in pending_turns(methods, jobs, results, turn):
            env = method_env(m, jobs[0].world, houses_dir, scores_wait_s, out_dir / "llm-cache.sqlite", extra_env)
            log_dir = out_dir / "logs" / m.label.replace("@", "-at-")
            with MethodRunner(m, env, houses_dir, max_steps, episode_timeout_s, topology, log_dir) as runner:
                for job in pending:
                    results.append(runner.run(job, out_dir if job.key in plot_jobs else None))
                    progress.update(1)
                    progress.set_postfix_str(_running_success(results.rows))
    finally:
        progress.close()
    return results


def method_env(m: EvalMethod, world: str, houses_dir: Path | None, scores_wait_s: float, llm_cache: Path,
               extra_env: dict[str, str] | None = None) -> dict[str, str]:
    """The settings of the stack that runs one method's episodes."""
    # a request to the embedded model may queue behind others on 2 shared cores: a 30 s HTTP timeout
    # would fail it, leave clusters unscored and make the episode depend on timing
    # a benchmark measures the method, so the robot's spending limit is off (LFG_LLM_MAX_SETS_PER_MIN)
    env = {"LFG_LOG_LEVEL": "WARNING", "LFG_LLM_MAX_SETS_PER_MIN": "0", **scores_wait_env(scores_wait_s),
           "LFG_LLM_TIMEOUT_S": os.environ.get("LFG_LLM_TIMEOUT_S", str(max(30.0, scores_wait_s))),
           "LFG_LLM_CACHE_PATH": str(llm_cache.resolve()), **(extra_env or {}), **m.env()}
    if houses_dir is not None and world == "gibson":
        env["LFG_SIM_GIBSON_DIR"] = str(houses_dir.resolve())
    if houses_dir is not None and world == "file":  # the sim opens house files only there
        env["LFG_SIM_HOUSE_DIRS"] = str(houses_dir.resolve())
    return env


class MethodRunner:
    """One method's stack, its client session and its oracle and score audit: episodes, one row each.

    `lfg eval` opens one per method and turn; a cluster worker keeps one open across the episodes it is given."""

    def __init__(self, m: EvalMethod, env: dict[str, str], houses_dir: Path | None, max_steps: int,
                 episode_timeout_s: float, topology: str, log_dir: Path) -> None:
        self.method, self.houses_dir = m, houses_dir
        self.max_steps, self.episode_timeout_s, self.topology = max_steps, episode_timeout_s, topology
        robot = f"eval-{re.sub(r'[^a-z0-9-]', '-', m.label)}"
        if topology == "inproc":
            from lab.inproc import InprocStack

            self.stack = InprocStack(robot, env)
        else:
            self.stack = Stack.on_free_ports(robot, env=env, log_dir=log_dir)
        self.session = self.oracle = self.audit = None
        self.camera = _sim_camera(env)  # the truth counts the goal instances the sim's camera can see

    def __enter__(self) -> "MethodRunner":
        try:
            self.stack.ensure(self.method.services, timeout_s=120)
            self.session = open_session([self.stack.router_endpoint], timeout_s=30)
            self.oracle, self.audit = _listeners(self.method, self.session, self.stack.robot_id, self.camera)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for listener in (self.oracle, self.audit):
            if listener is not None:
                listener.close()
        if self.session is not None:
            self.session.close()
        self.oracle = self.audit = self.session = None
        self.stack.stop()

    def run(self, job: EpisodeJob, plot_dir: Path | None = None) -> dict[str, Any]:
        return _run_job(self.method, job, self.session, self.stack.robot_id, self.oracle, self.audit, self.camera,
                        self.houses_dir, self.max_steps, self.episode_timeout_s, self.topology, plot_dir)


def _listeners(m: EvalMethod, session, robot: str, camera: CameraModel) -> tuple[Any, Any]:
    """(the oracle scorer of an oracle method, the score audit of a scored one), each None where not."""
    oracle = audit = None
    if m.name in ORACLES:
        from lab.oracle import OracleScorer

        oracle = OracleScorer(session, robot, negatives=ORACLE_METHODS[m.name].negatives, camera=camera,
                              target_auc=m.target_auc)
    if m.scored:
        from lab.oracle import ScoreAudit

        audit = ScoreAudit(session, robot, camera=camera)
    return oracle, audit


def _run_job(m: EvalMethod, job: EpisodeJob, session, robot: str, oracle, audit, camera: CameraModel,
             houses_dir: Path | None, max_steps: int, episode_timeout_s: float, topology: str,
             plot_dir: Path | None) -> dict[str, Any]:
    """One episode's row; an episode the sim refuses (or whose world the oracle cannot load) is a refused row."""
    try:
        if oracle is not None:
            oracle.prepare(_world_of(job, houses_dir))
    except ValueError as exc:  # the world's files: the same error the sim will answer with
        return _refused(m, job, str(exc), topology)
    recorder = EpisodeRecorder(session, robot) if plot_dir is not None else None
    wall = time.monotonic()
    try:
        _, result, status = run_episode(session, robot, timeout_s=episode_timeout_s, world=job.world, seed=job.seed,
                                        house=job.house, episode_index=job.episode_index, max_steps=max_steps)
    except EpisodeRefused as exc:  # the episode set's fault, not the method's: a row that says so
        if recorder is not None:
            recorder.close()
        return _refused(m, job, exc.reason, topology)
    if recorder is not None:
        _draw(recorder, m, job, result, plot_dir, _world_of(job, houses_dir), camera)
    audited = (audit.take(_world_of(job, houses_dir), result.episode_id, result.goal_category)
               if audit is not None else None)
    return episode_row(m, job, result, status, time.monotonic() - wall, topology, audited)


def _refused(m: EvalMethod, job: EpisodeJob, reason: str, topology: str) -> dict[str, Any]:
    log.warning("episode refused", extra={"method": m.label, "job": job.key, "reason": reason[:300]})
    return refused_row(m, job, reason, topology)


def _draw(recorder: EpisodeRecorder, m: EvalMethod, job: EpisodeJob, result: EpisodeResult, out_dir: Path,
          world, camera: CameraModel) -> None:
    from lab.oracle import goal_points

    time.sleep(0.2)  # the last map message may trail the result
    recorder.close()
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", f"{m.label}-{result.house}-{job.episode_index}-s{job.seed}")
    recorder.draw(out_dir / "trajectories" / f"{name}.png",
                  title=f"{m.label} {result.house} goal={result.goal_category} "
                        f"success={result.success} spl={result.spl:.2f}",
                  goal_xy=goal_points(world, result.goal_category, camera))


def episode_row(m: EvalMethod, job: EpisodeJob, result: EpisodeResult, status: dict[str, Any], wall_s: float,
                topology: str, audited: list[list[float]] | None) -> dict[str, Any]:
    return {"method": m.label, "job": job.key, "world": job.world, "house": result.house,
            "episode_id": result.episode_id, "episode_index": job.episode_index,
            "goal": result.goal_category, "success": result.success, "spl": result.spl,
            "soft_spl": result.soft_spl, "dtg_m": result.dtg_m, "steps": result.steps,
            "path_length_m": result.path_length_m, "geodesic_start_m": result.geodesic_start_m,
            "end_reason": result.end_reason, "llm_requests": status.get("llm_requests", 0),
            "llm_tokens": status.get("llm_tokens", 0), "llm_prompt_tokens": status.get("llm_prompt_tokens", 0),
            "llm_completion_tokens": status.get("llm_completion_tokens", 0),
            "llm_cache_hits": status.get("llm_cache_hits", 0),
            "turn_backs": status.get("turn_backs"),  # None: the planner's status never came
            "language_misses": status.get("language_misses"),  # scores the robot checked: wrong
            "timed_out_steps": status.get("timed_out_steps"),  # > 0: timing shaped the episode
            "timed_out_by": status.get("timed_out_by"),  # which inputs were given up on, in steps
            "wall_s": round(wall_s, 3), "seed": job.seed, "topology": topology,
            "cluster_threshold_m": m.cluster_threshold_m, "code_version": code_version(),
            "score_audit": audited}  # [truth, pos, neg] per scored cluster; None: nothing scores


def refused_row(m: EvalMethod, job: EpisodeJob, reason: str, topology: str) -> dict[str, Any]:
    """The row of an episode the sim would not run: done (a rerun does not ask again), and left out of every
    metric (results.load_results), but counted in the report."""
    return {"method": m.label, "job": job.key, "world": job.world, "house": job.house,
            "episode_index": job.episode_index, "seed": job.seed, "end_reason": "refused", "refusal": reason[:500],
            "topology": topology, "cluster_threshold_m": m.cluster_threshold_m, "code_version": code_version()}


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
        if "success" in row:  # not a refused episode
            by_method.setdefault(row["method"], []).append(bool(row["success"]))
    return " ".join(f"{name} {100 * sum(v) / len(v):.0f}%" for name, v in by_method.items())
