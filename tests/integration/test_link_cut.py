"""The link between the robot's router and the laptop's cut for 10 s mid-episode, in realtime: the robot goes on
exploring without the laptop's scores, never stops for longer than its action deadline, and the scores come
again once the link is back. Nothing crashes."""

from __future__ import annotations

import threading
import time

import pytest

from lab.episode_client import run_episode
from lab.stack import ROBOT_SERVICES, Stack, free_endpoint
from shared.bus import open_session
from shared.keys import Stream, key_expr

from .link_proxy import LinkProxy

pytestmark = pytest.mark.integration

CUT_S = 10.0


def _stamps(session, robot: str, stream: Stream) -> list[float]:
    stamps: list[float] = []
    session.declare_subscriber(key_expr(robot, stream), lambda _s: stamps.append(time.monotonic()))
    return stamps


@pytest.mark.timeout(300)
def test_a_cut_link_to_the_laptop_stops_the_scores_not_the_robot(tmp_path):
    robot_env = {"LFG_SIM_MODE": "realtime", "LFG_PLANNER_POLICY": "lfg", "LFG_SIM_ACTION_TIMEOUT_S": "2"}
    with Stack.on_free_ports("cut1", log_dir=tmp_path / "robot", env=robot_env) as robot:
        robot.ensure(ROBOT_SERVICES, timeout_s=90)
        proxy = LinkProxy(int(robot.router_endpoint.rsplit(":", 1)[1]))
        laptop = Stack.on_free_ports("cut1", log_dir=tmp_path / "laptop", env={
            "LFG_LLM_VARIANT": "random", "LFG_LLM_CACHE_PATH": "",
            "LFG_ROUTER_CONNECT": f"tcp/127.0.0.1:{proxy.port}"})
        laptop.router_endpoint = free_endpoint()
        with laptop:
            laptop.ensure(("llm",), timeout_s=90)
            session = open_session([robot.router_endpoint], timeout_s=10)
            actions, scores = _stamps(session, "cut1", Stream.ACTION), _stamps(session, "cut1", Stream.SCORES)
            outcome: dict = {}
            runner = threading.Thread(target=lambda: outcome.update(result=run_episode(
                session, "cut1", timeout_s=240, world="rich", seed=20, max_steps=500)[1]))
            runner.start()
            deadline = time.monotonic() + 60
            while not scores and time.monotonic() < deadline:
                time.sleep(0.1)
            assert scores, "no scores before the cut"
            time.sleep(2.0)
            cut_at = time.monotonic()
            proxy.cut()
            time.sleep(CUT_S)
            proxy.restore()
            restored_at = time.monotonic()
            while not [t for t in scores if t > restored_at] and time.monotonic() - restored_at < 60:
                time.sleep(0.1)
            runner.join(timeout=240)
            crashed = [n for n, p in {**robot.processes, **laptop.processes}.items() if p.poll() is not None]
            session.close()
        proxy.close()
    result = outcome["result"]
    during = [t for t in scores if cut_at + 0.5 < t < restored_at]
    back = [t - restored_at for t in scores if t > restored_at]
    gaps = [b - a for a, b in zip(actions, actions[1:])]
    cut_gap = max(b - a for a, b in zip(actions, actions[1:]) if cut_at - 1 < a < restored_at)
    print(f"\nlink cut {CUT_S:.0f} s: {len(during)} scores during it, the first again {back[0]:.1f} s after the "
          f"restore; "
          f"longest pause between actions {max(gaps):.2f} s (during the cut {cut_gap:.2f} s); episode "
          f"{result.end_reason} after {result.steps} steps; services exited: {crashed or 'none'}")
    assert not crashed
    assert back, "no scores after the link came back"
    assert max(gaps) < 2.0  # LFG_SIM_ACTION_TIMEOUT_S: the robot never waited that long for an action
    assert len(during) <= 1  # one may have been on its way when the link went
