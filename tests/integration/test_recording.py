"""An episode recorded to .rrd (rerun) and .mcap (Foxglove, ros2 bag), both read back with their own tools,
and the .mcap played back onto a fresh bus: the same messages on the same keys, in the same order."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest

from lab.episode_client import run_episode
from lab.recording import Recorder, read_wire, replay, write
from lab.stack import ROBOT_SERVICES, Stack
from shared.bus import open_session
from shared.keys import Stream

pytestmark = pytest.mark.integration

RERUN = Path(sys.executable).with_name("rerun")
ROS_TOPICS = ["/lfg_nav/map", "/lfg_nav/pose", "/lfg_nav/markers", "/camera/image"]
ENV = {"LFG_PLANNER_POLICY": "lfg", "LFG_LLM_VARIANT": "embedding", "LFG_LLM_CACHE_PATH": ""}


def _rrd_rows(path: Path) -> Counter:
    """Rows per entity, as rerun's own reader prints them."""
    printed = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=120,
                             env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})
    assert printed.returncode == 0, printed.stderr[-2000:]
    rows: Counter = Counter()
    for match in re.finditer(r"with (\d+) rows .* - (/\S+) - data columns: \[([^\]]*)\]", printed.stdout):
        rows[(match.group(2), match.group(3).split(":")[0])] += int(match.group(1))
    return rows


@pytest.mark.timeout(300)
def test_an_episode_recorded_reads_back_in_rerun_and_mcap_and_replays_the_same_sequence(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with Stack.on_free_ports("rec", log_dir=tmp_path, env=ENV) as stack:
        stack.ensure((*ROBOT_SERVICES, "llm"), timeout_s=120)
        session = open_session([stack.router_endpoint], timeout_s=10)
        recorder = Recorder(session, stack.robot_id)
        _, result, _ = run_episode(session, stack.robot_id, timeout_s=200, world="procedural", seed=3, max_steps=60)
        time.sleep(0.5)
        entries = recorder.stop()
        session.close()
    by_stream = Counter(e.stream for e in entries)
    rrd_counts = write(entries, tmp_path / "episode.rrd")
    mcap_counts = write(entries, tmp_path / "episode.mcap")

    rows = _rrd_rows(tmp_path / "episode.rrd")
    with (tmp_path / "episode.mcap").open("rb") as f:  # mcap-ros2-support decodes the ROS 2 channels itself
        decoded = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=ROS_TOPICS)
        ros = Counter((channel.topic, type(message).__name__) for _, channel, _, message in decoded)
    print(f"\n{result.steps} steps, {len(entries)} bus messages {({s.path: n for s, n in by_stream.items()})}\n"
          f"rrd rows {dict(rows)}\n"
          f"mcap ROS 2 messages {dict(ros)}")
    assert rows[("/camera", "Image")] == by_stream[Stream.FRAME] == rrd_counts["camera"] > 0
    assert rows[("/map", "EncodedImage")] == rows[("/map/path", "LineStrips2D")] == by_stream[Stream.MAP_GRID]
    assert rows[("/map/frontiers", "Points2D")] > 0 and rows[("/map/clusters", "Points2D")] > 0
    assert rows[("/h/chosen", "Scalars")] > 0
    assert ros[("/lfg_nav/map", "OccupancyGrid")] == ros[("/lfg_nav/pose", "PoseStamped")] == \
        by_stream[Stream.MAP_GRID]
    assert ros[("/camera/image", "Image")] == by_stream[Stream.FRAME]
    assert ros[("/lfg_nav/markers", "MarkerArray")] == by_stream[Stream.SUBGOAL] > 0
    assert sum(n for topic, n in mcap_counts.items() if topic.startswith("lfg/")) == len(entries)

    # played back onto a bus of its own, as fast as it goes
    wire = read_wire(tmp_path / "episode.mcap")
    assert [(e.key, e.payload) for e in wire] == [(e.key, e.payload) for e in entries]
    with Stack.on_free_ports("rec", log_dir=tmp_path / "replay") as bus:
        bus.ensure((), timeout_s=30)
        session = open_session([bus.router_endpoint], timeout_s=10)
        heard: dict[str, list[bytes]] = defaultdict(list)
        lock = threading.Lock()

        def hear(sample) -> None:
            with lock:
                heard[str(sample.key_expr)].append(sample.payload.to_bytes())

        listener = session.declare_subscriber("lfg/**", hear)
        sent = replay(session, wire, speed=0)
        deadline = time.monotonic() + 20
        while sum(map(len, heard.values())) < sent and time.monotonic() < deadline:
            time.sleep(0.1)
        listener.undeclare()
        session.close()
    recorded: dict[str, list[bytes]] = defaultdict(list)
    for e in entries:
        recorded[e.key].append(e.payload)
    print(f"replayed {sent} messages; heard {sum(map(len, heard.values()))}")
    assert sent == len(entries) and dict(heard) == dict(recorded)
