"""schemathesis against every service's OpenAPI, on the running stack: no server error, no response that breaks
its schema (issue: /metrics was declared JSON and answered text on all five services)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from lab.stack import ALL_SERVICES

pytestmark = pytest.mark.integration

SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")


@pytest.mark.parametrize("service", ALL_SERVICES)
def test_every_route_keeps_to_its_openapi_schema(stack, service):
    url = f"http://127.0.0.1:{stack.http_ports[service]}/openapi.json"
    run = subprocess.run([str(SCHEMATHESIS), "run", url, "--checks", "all", "--max-examples", "30",
                          "--seed", "1", "--no-color"], capture_output=True, text=True, timeout=300)
    summary = [line for line in run.stdout.splitlines() if "generated" in line or "issues found" in line.lower()]
    print(f"\n{service}: {' | '.join(s.strip(' =') for s in summary)}")
    assert run.returncode == 0, run.stdout[-3000:]


@pytest.mark.parametrize("service", ALL_SERVICES)
def test_no_route_changes_state(stack, service):
    """REST is for looking: a route that changed state would need a token (docs/architecture.md, "Who may
    act"), so none may exist without one."""
    paths = httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/openapi.json", timeout=10).json()["paths"]
    methods = {method.upper() for operations in paths.values() for method in operations}
    assert methods == {"GET"}, f"{service} serves {sorted(methods)} on {sorted(paths)}"
