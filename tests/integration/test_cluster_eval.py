"""`lfg eval --cluster`: a real Dask scheduler and two real workers on 127.0.0.1 run the episodes; the rows equal a
local run's, a rerun resumes, and a worker killed mid-episode costs only the episode it had in flight."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from lab.eval.compare import compare_runs
from lab.eval.jobs import episode_jobs, parse_methods
from lab.eval.run import run_eval
from lab.stack import REPO_ROOT, free_port

pytestmark = pytest.mark.integration

LOOPBACK = "127.0.0.1"


def _dask(args: list[str], log: Path) -> subprocess.Popen:
    command = [sys.executable, "-c", "import sys; from dask.__main__ import main; sys.exit(main())", *args]
    return subprocess.Popen(command, stdout=log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            cwd=str(REPO_ROOT))


def _wait_for_workers(address: str, count: int, timeout_s: float = 60.0) -> None:
    from distributed import Client

    with Client(address, timeout=timeout_s) as client:
        client.wait_for_workers(count, timeout=timeout_s)


@pytest.fixture()
def cluster(tmp_path):
    port = free_port()
    address = f"tcp://{LOOPBACK}:{port}"
    # --no-dashboard would still open an HTTP port on 0.0.0.0 (seen here): the dashboard is bound to loopback instead
    http = ["--dashboard-address", f"{LOOPBACK}:0"]
    procs = {"scheduler": _dask(["scheduler", "--host", LOOPBACK, "--port", str(port), *http],
                                tmp_path / "scheduler.log")}
    for name in ("worker-a", "worker-b"):
        procs[name] = _dask(["worker", address, "--host", LOOPBACK, "--nthreads", "1", "--no-nanny", *http,
                             "--local-directory", str(tmp_path / name)], tmp_path / f"{name}.log")
    try:
        _wait_for_workers(address, 2)
        yield address, procs
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.is_file() else []


def _sockets_off_loopback(procs: dict[str, subprocess.Popen]) -> list[str]:
    """Every inet socket of the cluster's processes (and their children) bound or connected elsewhere than
    127.0.0.1."""
    found = []
    for name, proc in procs.items():
        if proc.poll() is not None:
            continue
        parent = psutil.Process(proc.pid)
        for p in [parent, *parent.children(recursive=True)]:
            for conn in p.net_connections(kind="inet"):
                for addr in (conn.laddr, conn.raddr):
                    if addr and addr.ip != LOOPBACK:
                        found.append(f"{name} pid {p.pid}: {conn.status} {conn.laddr} -> {conn.raddr}")
    return found


def test_a_cluster_of_two_workers_gives_a_local_runs_rows_resumes_and_survives_a_dead_worker(tmp_path, cluster):
    address, procs = cluster
    methods = parse_methods("fbe")
    jobs = episode_jobs("procedural", 6, seed=3, houses_dir=None)
    settings = dict(max_steps=80, topology="inproc", plot_episodes=0)
    run_eval(methods, jobs, tmp_path / "local", **settings)

    out = tmp_path / "cluster"
    run_eval(methods, jobs[:2], out, cluster=address, **settings)
    first = (out / "results.jsonl").read_text().splitlines()
    assert len(first) == 2

    # the rest, with one worker killed once the next row has landed (both are then in the middle of an episode)
    errors: list[BaseException] = []

    def rest() -> None:
        try:
            run_eval(methods, jobs, out, cluster=address, **settings)
        except BaseException as exc:  # noqa: BLE001 - handed to the test's thread
            errors.append(exc)

    thread = threading.Thread(target=rest)
    thread.start()
    deadline = time.monotonic() + 120
    while len(_lines(out / "results.jsonl")) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    rows = _lines(out / "results.jsonl")
    assert len(rows) == 3, "no episode finished on the cluster"
    off_loopback = _sockets_off_loopback(procs)  # while both workers hold a stack with its own Zenoh router
    victim = rows[-1]["worker"]  # it has just taken its next episode
    procs[next(name for name in ("worker-a", "worker-b")
               if _worker_address(tmp_path / f"{name}.log") == victim)].kill()
    killed_at = len(rows)
    thread.join(timeout=300)
    assert not thread.is_alive() and not errors, errors
    assert not off_loopback, off_loopback

    rows = _lines(out / "results.jsonl")
    assert (out / "results.jsonl").read_text().splitlines()[:2] == first  # resumed: the first two never ran again
    assert sorted(r["job"] for r in rows) == sorted(j.key for j in jobs)  # every episode once
    survivors = {r["worker"] for r in rows[killed_at:]}
    assert victim not in survivors and len(survivors) == 1  # the dead worker's episode ran on the other
    comparison = compare_runs(_lines(tmp_path / "local" / "results.jsonl"), rows)["fbe"]
    assert comparison.compared == 6 and comparison.identical, comparison.differences


def _worker_address(log: Path) -> str | None:
    for line in log.read_text().splitlines():
        if "Start worker at:" in line:
            return line.split("Start worker at:")[1].strip()
    return None
