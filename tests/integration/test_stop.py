"""SIGTERM ends a service even while one input keeps its loop busy (issue: a sim loading a huge house
ignored SIGTERM for minutes). An idle service stops at once and cleanly; a busy one is ended after the
grace period, saying so."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from lab.stack import REPO_ROOT, Stack
from shared.runner import STOP_GRACE_S

pytestmark = pytest.mark.integration

# a service whose every tick works for a minute, in small steps of Python (as a long load does)
BUSY_SERVICE = """
import time
from shared.config import BusSettings
from shared.runner import ServiceShell, run_service

class Busy(ServiceShell):
    name = "busy"
    def setup(self, ctx):
        pass
    def state(self):
        return {}
    def tick(self, now_s):
        print("busy", flush=True)
        end = time.monotonic() + {busy_s}
        while time.monotonic() < end:
            sum(range(1000))

run_service(Busy(), BusSettings(), 0)
"""


def _start(stack: Stack, busy_s: float) -> subprocess.Popen:
    env = {**os.environ, "LFG_ROUTER": stack.router_endpoint, "LFG_ROBOT_ID": stack.robot_id,
           "PYTHONPATH": str(REPO_ROOT)}
    process = subprocess.Popen([sys.executable, "-c", BUSY_SERVICE.replace("{busy_s}", str(busy_s))], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=str(REPO_ROOT))
    assert process.stdout.readline().strip() == "busy", "the service did not start"
    return process


@pytest.mark.timeout(120)
@pytest.mark.parametrize("busy_s, exit_code", [(0.0, 0), (60.0, 1)])
def test_sigterm_ends_a_service_busy_or_not(tmp_path, busy_s, exit_code):
    with Stack.on_free_ports("stop", log_dir=tmp_path) as stack:
        stack.ensure((), timeout_s=30)
        process = _start(stack, busy_s)
        time.sleep(0.5)
        sent = time.monotonic()
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=STOP_GRACE_S + 20)
        took_s = time.monotonic() - sent
        output = process.stdout.read()
    print(f"\nbusy {busy_s:.0f} s a tick: SIGTERM ended it in {took_s:.1f} s with code {code}")
    assert code == exit_code, output
    assert took_s < STOP_GRACE_S + 5
    assert ("did not stop in time" in output) == (exit_code == 1), output
