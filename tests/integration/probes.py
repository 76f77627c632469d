"""Reading a running service's REST endpoints from the tests."""

from __future__ import annotations

import httpx

from lab.stack import Stack


def metric(stack: Stack, service: str, name: str, **labels: str) -> float:
    """Sum of a Prometheus metric's samples whose labels include `labels`."""
    text = httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/metrics", timeout=5).text
    total = 0.0
    for line in text.splitlines():
        if line.startswith("#") or not line.startswith(name):
            continue
        if all(f'{k}="{v}"' in line for k, v in labels.items()):
            total += float(line.rsplit(" ", 1)[1])
    return total


def state(stack: Stack, service: str) -> dict:
    return httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/state", timeout=5).json()
