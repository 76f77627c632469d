"""Malformed input on every key while an episode runs: no service dies, the episode ends, each payload is counted.

Payloads are generated from a seed (raw bytes, maps of a stream's kind holding any msgpack values under its own
field names, real messages with one field replaced) and checked locally: one that would decode is not sent, so
that every payload a service receives is one it must refuse and count (lfg_messages_rejected_total).
"""

from __future__ import annotations

import random
import threading
import time
from collections import Counter

import httpx
import msgpack
import pytest

from lab.episode_client import run_episode
from lab.stack import ALL_SERVICES
from shared.keys import EPISODE_CONTROL, LLM_USAGE, Stream, key_expr
from shared.messages import DecodeError, EpisodeRequest, LlmUsageQuery, Message, decode, stream_types
from tests.integration.probes import metric

pytestmark = pytest.mark.integration

ROBOT = "it1"
PAYLOADS_PER_STREAM = 800  # 14 streams: 11,200 payloads, and 2 x 150 queries
QUERIES_PER_ENDPOINT = 150


SCALARS = (
    lambda rng: None,
    lambda rng: rng.random() < 0.5,
    lambda rng: rng.choice([0, 1, -1, 2 ** 31, -(2 ** 63), 2 ** 64 - 1, rng.randrange(-1000, 1000)]),
    lambda rng: rng.choice([0.0, -0.0, 1e308, -1e308, float("nan"), float("inf"), rng.uniform(-1e4, 1e4)]),
    lambda rng: "".join(rng.choice("ab/*$#?\u00e9\u0000 ") for _ in range(rng.randrange(12))),
    lambda rng: rng.randbytes(rng.randrange(64)),
    lambda rng: "chair",
    lambda rng: ROBOT,
    lambda rng: {"kind": "frame", "schema_version": [1]},
)


def any_value(rng: random.Random, depth: int = 0):
    """A msgpack value of any type, lists and maps nested up to three levels."""
    pick = rng.randrange(len(SCALARS) + (2 if depth < 3 else 0))
    if pick < len(SCALARS):
        return SCALARS[pick](rng)
    if pick == len(SCALARS):
        return [any_value(rng, depth + 1) for _ in range(rng.randrange(5))]
    return {str(any_value(rng, depth + 1))[:8]: any_value(rng, depth + 1) for _ in range(rng.randrange(4))}


def fuzz_payload(rng: random.Random, expected: type[Message]) -> bytes:
    form = rng.randrange(3)
    if form == 0:
        return rng.randbytes(rng.randrange(200))
    names = sorted(set(expected.model_fields) | {"schema_version", "robot_id", "seq", "stamp_s"})
    body = {name: any_value(rng) for name in rng.sample(names, rng.randrange(1, len(names) + 1))}
    if form == 2:  # a plausible envelope around the garbage
        body.update(schema_version=rng.choice([1, 1, [1], {"v": 1}, "1", 1.0, None]), robot_id=ROBOT, seq=1,
                    stamp_s=1.0)
    body["kind"] = expected.kind if rng.random() < 0.9 else any_value(rng)
    return msgpack.packb(body, use_bin_type=True)


def refused(payload: bytes, expected: type[Message]) -> bool:
    try:
        decode(payload, expected)
    except DecodeError:
        return True
    return False


def counters(stack, service: str) -> tuple[float, float, float]:
    """(stream payloads rejected, inputs dropped by a full inbox, handler errors) so far."""
    rejected = metric(stack, service, "lfg_messages_rejected_total")
    queries = metric(stack, service, "lfg_messages_rejected_total", stream="query")
    return (rejected - queries, metric(stack, service, "lfg_inbox_dropped_total"),
            metric(stack, service, "lfg_handler_errors_total"))


def send_fuzz(session, rng: random.Random) -> tuple[Counter[str], Counter[str]]:
    """Payloads on every stream key, then queries on both endpoints; (sent per stream, replies by kind)."""
    types = stream_types()
    sent: Counter[str] = Counter()
    publishers = {stream: session.declare_publisher(key_expr(ROBOT, stream)) for stream in Stream}
    for i in range(PAYLOADS_PER_STREAM):
        for stream, publisher in publishers.items():
            payload = fuzz_payload(rng, types[stream])
            if refused(payload, types[stream]):
                publisher.put(payload)
                sent[stream.path] += 1
        if i % 50 == 49:
            time.sleep(0.05)  # about the rate of a busy robot's own traffic, not a flood that fills the inboxes
    for publisher in publishers.values():
        publisher.undeclare()
    replies: Counter[str] = Counter()
    for endpoint, expected in ((EPISODE_CONTROL, EpisodeRequest), (LLM_USAGE, LlmUsageQuery)):
        for _ in range(QUERIES_PER_ENDPOINT):
            payload = fuzz_payload(rng, expected)
            if refused(payload, expected):
                for reply in session.get(key_expr(ROBOT, endpoint), payload=payload, timeout=5.0):
                    replies["error" if reply.err is not None else "ok"] += 1
    return sent, replies


def test_ten_thousand_malformed_payloads_on_every_key_during_an_episode_kill_nothing(stack, session):
    before = {service: counters(stack, service) for service in ALL_SERVICES}
    episode: dict = {}

    def run() -> None:
        try:
            episode["out"] = run_episode(session, ROBOT, timeout_s=600, world="procedural", seed=4, max_steps=300)
        except Exception as exc:  # reported by the assertion below
            episode["error"] = exc

    runner = threading.Thread(target=run)
    runner.start()
    time.sleep(1.0)  # the episode has started
    started = time.monotonic()
    sent, replies = send_fuzz(session, random.Random(47))
    fuzz_s = time.monotonic() - started
    deadline = time.monotonic() + 600
    while runner.is_alive() and time.monotonic() < deadline:
        dead = {name: p.returncode for name, p in stack.processes.items() if p.poll() is not None}
        assert not dead, f"services died under the fuzz: {dead}"
        runner.join(timeout=0.5)

    assert "error" not in episode, episode.get("error")
    _, result, _ = episode["out"]
    assert result.end_reason in ("stop", "max_steps") and result.steps > 0
    for name, process in stack.processes.items():
        assert process.poll() is None, f"{name} exited with {process.returncode}"
    for service in ALL_SERVICES:
        health = httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/healthz", timeout=5)
        assert health.status_code == 200, service
    time.sleep(1.0)  # the last rejections are counted
    counted = {}
    for service in ALL_SERVICES:
        rejected, dropped, errors = (now - then for now, then in zip(counters(stack, service), before[service]))
        # what this service subscribes to: the streams on which it received anything at all
        streams = [s for s in Stream if metric(stack, service, "lfg_messages_received_total", stream=s.path) > 0]
        expected = sum(sent[s.path] for s in streams)
        counted[service] = (int(rejected), int(dropped), expected)
        assert errors == 0, f"{service}: {errors} handler errors"
        # reliable streams: each payload reached each subscriber, and each was refused or dropped, and counted
        assert rejected + dropped == expected, f"{service}: {rejected} rejected + {dropped} dropped of {expected}"
    query_rejections = sum(metric(stack, s, "lfg_messages_rejected_total", stream="query") for s in ALL_SERVICES)
    assert replies["ok"] == 0 and replies["error"] > 0 and query_rejections >= replies["error"]
    print(f"\nfuzz: {sum(sent.values())} payloads on {len(sent)} keys and {replies['error']} queries in {fuzz_s:.1f} s "
          f"during a {result.steps}-step episode ({result.end_reason}); 0 crashes; rejected, dropped, sent per "
          f"service: {counted}")
