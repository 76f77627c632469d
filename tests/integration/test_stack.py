"""The whole search loop over a real router, every service in its own process."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import Counter

import httpx
import msgpack
import numpy as np
import pytest

from lab.episode_client import run_episode
from lab.stack import ALL_SERVICES
from services.sim.generator import generate_house
from services.sim.house import house_from_dict, save_house
from shared.keys import Stream, key_expr, stream_of
from tests.integration.probes import metric

pytestmark = pytest.mark.integration

ROBOT = "it1"
MAX_STEPS = 200


class FlowCounter:
    """Counts every message on the robot's streams during an episode."""

    def __init__(self, session) -> None:
        self.counts: Counter[Stream] = Counter()
        self._sub = session.declare_subscriber(f"lfg/{ROBOT}/**", self._on)

    def _on(self, sample) -> None:
        try:
            self.counts[stream_of(str(sample.key_expr))] += 1
        except ValueError:
            pass

    def close(self) -> None:
        self._sub.undeclare()


def test_services_answer_health_state_and_metrics(stack):
    for service in ALL_SERVICES:
        base = f"http://127.0.0.1:{stack.http_ports[service]}"
        health = httpx.get(f"{base}/healthz", timeout=5).json()
        assert health["service"] == service and health["bus_connected"] is True
        assert httpx.get(f"{base}/state", timeout=5).json()["service"] == service
        assert "lfg_messages_received_total" in httpx.get(f"{base}/metrics", timeout=5).text
        declared = httpx.get(f"{base}/openapi.json", timeout=5).json()["paths"]["/metrics"]["get"]["responses"]
        assert list(declared["200"]["content"]) == ["text/plain"], service


def test_fbe_episode_on_a_generated_house_runs_to_the_end_with_every_stream_flowing(stack, session):
    flow = FlowCounter(session)
    started, result, status = run_episode(session, ROBOT, timeout_s=300, world="procedural", seed=4,
                                          max_steps=MAX_STEPS)
    time.sleep(0.3)
    flow.close()
    assert result.episode_id == started.episode_id
    assert result.end_reason in ("stop", "max_steps")
    assert 0 < result.steps <= MAX_STEPS
    assert 0.0 <= result.spl <= 1.0 and (result.spl > 0) == result.success
    # lockstep: one frame per step (plus the first), and each frame goes through every stage
    assert flow.counts[Stream.ACTION] == result.steps
    assert flow.counts[Stream.FRAME] >= result.steps
    for stream in (Stream.DETECTIONS, Stream.MAP_GRID, Stream.FRONTIERS, Stream.CLUSTERS):
        assert flow.counts[stream] >= result.steps, stream
    assert flow.counts[Stream.TASK] == 1 and flow.counts[Stream.RESULT] == 1
    assert status["planner_steps"] == result.steps


def test_episode_in_a_house_file_runs_to_the_end(stack, session, tmp_path):
    path = tmp_path / "house.json"
    save_house(generate_house(11), path)
    _, result, _ = run_episode(session, ROBOT, timeout_s=300, world="file", house=str(path), seed=0,
                               max_steps=MAX_STEPS)
    assert result.house == "gen-11"
    assert result.end_reason in ("stop", "max_steps") and result.steps > 0


def _narrow_door_house(tmp_path, gap_m: float):
    """Two rooms joined by a 0.7 m door that a cabinet narrows to gap_m; the toilet is behind it."""
    cabinet_depth = 0.7 - gap_m + 0.2  # 0.2 m of it stands beside the door, against the wall
    house = house_from_dict({
        "format": "lfg-house/1", "name": "narrow-door",
        "rooms": [{"id": "hall", "type": "hallway", "polygon": [[0, 0], [3, 0], [3, 3], [0, 3]]},
                  {"id": "bath", "type": "bathroom", "polygon": [[3, 0], [6, 0], [6, 3], [3, 3]]}],
        "doors": [{"rooms": ["hall", "bath"], "segment": [[3.0, 1.0], [3.0, 1.7]]}],
        "objects": [{"id": "cabinet", "category": "cabinet", "room": "hall", "size": [0.3, cabinet_depth],
                     "center": [2.8, 1.0 + (0.7 - gap_m) - cabinet_depth / 2], "yaw": 0.0, "height": 1.0},
                    {"id": "toilet", "category": "toilet", "room": "bath", "center": [5.5, 2.4],
                     "size": [0.4, 0.6], "yaw": 0.0, "height": 0.8}]})
    path = save_house(house, tmp_path / "narrow.json")
    (tmp_path / "narrow.episodes.json").write_text(json.dumps([{
        "episode_id": "through-the-door", "start": [1.0, 1.35], "heading_rad": math.pi,
        "object_category": "toilet"}]))
    return path


def test_fbe_finds_the_goal_behind_a_doorway_barely_wider_than_its_inflated_map_allows(stack, session, tmp_path):
    # 0.5 m of doorway for a 0.36 m robot, 0.46 m of it taken by the inflation (radius + margin on each
    # side): the path must run down the middle of the gap, where a shortest path would graze the cabinet
    path = _narrow_door_house(tmp_path, gap_m=0.5)
    _, result, status = run_episode(session, ROBOT, timeout_s=300, world="file", house=str(path), seed=0,
                                    max_steps=MAX_STEPS)
    assert result.success, (result, status)
    assert result.spl > 0.5  # straight through, not after wandering


def test_same_seed_gives_the_same_episode(stack, session):
    outcomes = []
    for _ in range(2):
        _, result, _ = run_episode(session, ROBOT, timeout_s=300, world="procedural", seed=7, max_steps=60)
        outcomes.append((result.goal_category, result.steps, round(result.path_length_m, 6), result.success,
                         round(result.geodesic_start_m, 6)))
    assert outcomes[0] == outcomes[1]


def _frame_like(**overrides) -> bytes:
    """A frame-shaped payload with one thing wrong, to exercise the validation path past msgpack."""
    body = {"kind": "frame", "schema_version": 1, "robot_id": ROBOT, "seq": 1, "stamp_s": 1.0, "episode_id": "x",
            "frame_id": 0, "step": 0, "pose": {"x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0},
            "camera": {"width_px": 16, "height_px": 12, "fx_px": 9.7, "fy_px": 9.7, "cx_px": 7.5, "cy_px": 5.5,
                       "height_m": 0.88, "min_depth_m": 0.5, "max_depth_m": 5.0},
            "rgb": {"dtype": "uint8", "shape": [12, 16, 3], "data": bytes(12 * 16 * 3)},
            "depth": {"dtype": "float32", "shape": [12, 16], "data": np.ones((12, 16), np.float32).tobytes()}}
    body.update(overrides)
    return msgpack.packb(body, use_bin_type=True)


MALFORMED = [
    b"",
    b"\xc1\xff not msgpack",
    msgpack.packb([1, 2, 3]),
    msgpack.packb({"kind": "action", "schema_version": 99}),
    _frame_like(pose={"x_m": float("nan"), "y_m": 0.0, "yaw_rad": 0.0}),
    _frame_like(depth={"dtype": "float32", "shape": [5, 5], "data": bytes(100)}),
    _frame_like(schema_version=2),
    _frame_like(robot_id="someone-else"),
    b"\x00" * (17 * 1024 * 1024),
]
INPUTS = [Stream.FRAME, Stream.SEGMENTATION, Stream.TASK, Stream.DETECTIONS, Stream.MAP_GRID, Stream.FRONTIERS,
          Stream.CLUSTERS, Stream.GOAL_SIGHTING, Stream.SCORES, Stream.ACTION]


def test_malformed_messages_on_every_input_topic_do_not_stop_an_episode(stack, session):
    rejected_before = {s: metric(stack, s, "lfg_messages_rejected_total") for s in ALL_SERVICES}
    stop = threading.Event()

    def flood() -> None:
        publishers = [session.declare_publisher(key_expr(ROBOT, s)) for s in INPUTS]
        while not stop.is_set():
            for publisher in publishers:
                for payload in MALFORMED:
                    publisher.put(payload)
            time.sleep(0.05)

    flooder = threading.Thread(target=flood, daemon=True)
    flooder.start()
    try:
        _, result, _ = run_episode(session, ROBOT, timeout_s=300, world="procedural", seed=4, max_steps=MAX_STEPS)
    finally:
        stop.set()
        flooder.join(timeout=10)
    assert result.end_reason in ("stop", "max_steps") and result.steps > 0
    for service in ALL_SERVICES:
        assert metric(stack, service, "lfg_messages_rejected_total") > rejected_before[service], service
        assert httpx.get(f"http://127.0.0.1:{stack.http_ports[service]}/healthz", timeout=5).status_code == 200


def test_an_unknown_house_is_refused_with_a_clear_error(stack, session, tmp_path):
    from lab.episode_client import EpisodeError, start_episode

    with pytest.raises(EpisodeError, match="no house file"):  # inside LFG_SIM_HOUSE_DIRS, but not there
        start_episode(session, ROBOT, world="file", house=str(tmp_path / "house.json"), seed=0)
    with pytest.raises(EpisodeError, match="outside LFG_SIM_HOUSE_DIRS"):
        start_episode(session, ROBOT, world="file", house="/nonexistent/house.json", seed=0)
