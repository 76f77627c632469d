"""`lfg eval --cluster ADDRESS`: the same episodes, run by the workers of a Dask cluster.

Each episode is one task. A worker keeps one method's stack open (its own router and services on its own free
ports) across the episodes it is given, and opens another when a task of another method comes; tasks are
submitted method by method (or turn by turn), so a worker rarely switches. Rows come back to this process as
tasks finish and are appended to the one OUT/results.jsonl at once, so a rerun resumes exactly as a local
`lfg eval` does. When a worker dies, the scheduler gives its task in flight to another worker: the episode runs
again from its start, and nothing already written is lost.

Dask rather than Ray: a Dask worker is one Python process with one listening socket whose address is given on
its command line (`--host`), which is what keeps a test cluster on 127.0.0.1 and nothing else; it needs no
daemon beside the scheduler, and a lost worker's tasks are rescheduled by default. An episode is a few seconds
to minutes of one core, so neither engine's scheduling speed matters here.
"""

from __future__ import annotations

import atexit
import collections
import hashlib
import json
import logging
import sys
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lab.eval.jobs import EpisodeJob, EvalError, EvalMethod, ResultsLog, code_version, pending_turns

log = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class EpisodeTask:
    """One episode as a worker runs it: everything its stack is made from, and nothing of this machine's."""

    method: EvalMethod
    job: EpisodeJob
    houses_dir: str | None  # the same path on every worker (a shared or copied folder)
    scores_wait_s: float
    max_steps: int
    episode_timeout_s: float
    topology: str
    extra_env: tuple[tuple[str, str], ...]

    def stack_key(self) -> str:
        """Tasks with the same key can share one open stack."""
        fields = [self.method.label, self.houses_dir, self.scores_wait_s, self.max_steps, self.episode_timeout_s,
                  self.topology, self.extra_env, self.job.world]
        return hashlib.sha256(json.dumps(fields, default=str).encode()).hexdigest()[:16]


def run_on_cluster(address: str, methods: list[EvalMethod], jobs: list[EpisodeJob], out_dir: Path,
                   houses_dir: Path | None, scores_wait_s: float, max_steps: int, extra_env: dict[str, str] | None,
                   episode_timeout_s: float, topology: str, turn: int | None) -> ResultsLog:
    """Every (method, episode) not yet in OUT/results.jsonl, on the cluster's workers; the caller holds OUT's lock."""
    from distributed import Client, as_completed

    results = ResultsLog(out_dir / "results.jsonl")
    order = [(m, job) for m, pending in pending_turns(methods, jobs, results, turn) for job in pending]
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise EvalError(f"no Dask scheduler answers at {address}: {exc}") from None
    failures: list[str] = []
    by_worker: collections.Counter[str] = collections.Counter()
    progress = tqdm(total=len(methods) * len(jobs), initial=len(methods) * len(jobs) - len(order), desc="episodes",
                    unit="ep", file=sys.stderr, dynamic_ncols=True)
    try:
        _check_workers(client)
        env = tuple(sorted((extra_env or {}).items()))
        houses = str(houses_dir.resolve()) if houses_dir is not None else None
        futures = [
            # the priority keeps the order of a local run (method after method, or turn after turn), so that a
            # worker keeps its stack; pure=False: a rerun of an episode is a new task, never a cached one
            client.submit(run_episode_task, EpisodeTask(m, job, houses, scores_wait_s, max_steps, episode_timeout_s,
                                                        topology, env),
                          priority=-index, pure=False, key=f"lfg-episode-{index}-{_token()}")
            for index, (m, job) in enumerate(order)]
        for future in as_completed(futures):
            try:
                row = future.result()
                _check_version(row)
            except Exception as exc:  # a task that raised, or was given up on after its workers kept dying
                failures.append(f"{type(exc).__name__}: {exc}")
                log.error("cluster episode failed", extra={"error": failures[-1][:500]})
                continue
            results.append(row)
            by_worker[row["worker"]] += 1
            progress.update(1)
    finally:
        progress.close()
        client.close()
    log.info("cluster eval done", extra={"episodes_by_worker": dict(by_worker), "failed": len(failures)})
    if failures:
        raise EvalError(f"{len(failures)} of {len(order)} episodes failed on the cluster (a rerun runs them again); "
                        f"the first: {failures[0][:500]}")
    return results


def _check_workers(client) -> None:
    """Rows from other code must not mix with this run's: every worker must run this client's commit."""
    ours = code_version()
    theirs = client.run(code_version)
    if not theirs:
        raise EvalError("the cluster has no workers")
    strangers = {worker: version for worker, version in theirs.items() if version != ours}
    if strangers:
        raise EvalError(f"workers run other code than this client ({ours}): {strangers}")


def _check_version(row: dict[str, Any]) -> None:
    if row.get("code_version") != code_version():  # a worker that joined after the start
        raise EvalError(f"worker {row['worker']} ran code {row.get('code_version')}, this client {code_version()}")


def _token() -> str:
    return uuid.uuid4().hex[:12]


# --- on the worker ---

_open: dict[str, Any] = {}  # stack_key -> the MethodRunner open on this worker (at most one)
_open_lock = threading.Lock()


def run_episode_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one episode on this worker's stack for the task's method: its row, naming this worker."""
    from distributed import get_worker

    worker = get_worker()
    with _open_lock:  # a worker with several threads runs one episode at a time: they share its stack
        runner = _runner_for(task, Path(worker.local_directory))
        row = runner.run(task.job)
    return {**row, "worker": worker.address}


def _runner_for(task: EpisodeTask, scratch: Path):
    from lab.eval.run import MethodRunner, method_env

    key = task.stack_key()
    if key not in _open:
        close_runners()
        houses = Path(task.houses_dir) if task.houses_dir else None
        # the LLM cache lives on the worker's own disk: SQLite over a network share is not safe
        env = method_env(task.method, task.job.world, houses, task.scores_wait_s,
                         scratch / "lfg-eval" / f"llm-cache-{key}.sqlite", dict(task.extra_env))
        (scratch / "lfg-eval").mkdir(parents=True, exist_ok=True)
        runner = MethodRunner(task.method, env, houses, task.max_steps, task.episode_timeout_s, task.topology,
                              scratch / "lfg-eval" / "logs" / key)
        _open[key] = runner.__enter__()
    return _open[key]


def close_runners() -> None:
    while _open:
        _, runner = _open.popitem()
        try:
            runner.close()
        except Exception:  # a stack that will not stop must not keep the next one from starting
            log.exception("closing a worker's stack failed")


atexit.register(close_runners)
