"""The robot's router config (deploy/router-robot.json5) on a real router: who may log in, who may act.

The router is a Zenoh router opened from Python with the deploy file as it is, its secret paths pointed at
the files deploy/make-secrets.sh makes (a CA, certificates, passwords and the user dictionary) and its ports
at free ones."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from lab.episode_client import run_episode
from lab.stack import ROBOT_SERVICES, Stack, free_port
from shared.bus import BusUnavailable, open_session, zenoh_config

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
USERS = ("sim", "perception", "mapping", "planner", "llm", "laptop", "operator")


class RobotRouter:
    def __init__(self, folder: Path) -> None:
        subprocess.run(["bash", str(ROOT / "deploy" / "make-secrets.sh"), str(folder), "robot.local", "127.0.0.1"],
                       check=True, capture_output=True)
        self.folder = folder
        self.passwords = dict(line.split(":", 1) for line in (folder / "zenoh-users.txt").read_text().split())
        self.tcp = f"tcp/127.0.0.1:{free_port()}"
        self.tls = f"tls/127.0.0.1:{free_port()}"
        text = (ROOT / "deploy" / "router-robot.json5").read_text().replace("/run/secrets", str(folder))
        config_file = folder / "router-robot.json5"
        config_file.write_text(text)
        config = zenoh.Config.from_file(str(config_file))
        config.insert_json5("listen/endpoints", json.dumps([self.tcp, self.tls]))
        self.session = zenoh.open(config)

    def client(self, user: str | None, password: str | None = None, tls: bool = False,
               endpoint: str | None = None) -> zenoh.Session:
        credentials = (user, password if password is not None else self.passwords[user]) if user else None
        config = zenoh_config("client", connect=[endpoint or (self.tls if tls else self.tcp)],
                              credentials=credentials)
        if tls:
            for key, name in (("root_ca_certificate", "ca.pem"), ("connect_private_key", "laptop-key.pem"),
                              ("connect_certificate", "laptop-cert.pem")):
                config.insert_json5(f"transport/link/tls/{key}", json.dumps(str(self.folder / name)))
            config.insert_json5("transport/link/tls/enable_mtls", "true")
        return zenoh.open(config)

    def close(self) -> None:
        self.session.close()


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    running = RobotRouter(tmp_path_factory.mktemp("robot-secrets"))
    yield running
    running.close()


@pytest.mark.parametrize("user, password", [(None, None), ("planner", "wrong"), ("stranger", "anything")],
                         ids=["no credentials", "wrong password", "unknown user"])
def test_the_robot_router_refuses_a_session_that_cannot_log_in(router, user, password):
    started = time.monotonic()
    with pytest.raises(zenoh.ZError):
        router.client(user, password)
    print(f"\nrobot router: {user or 'no user'} refused in {time.monotonic() - started:.1f} s")


def test_the_tls_port_refuses_plain_tcp_and_takes_the_laptop_with_its_certificate(router):
    with pytest.raises(zenoh.ZError):
        router.client("laptop", endpoint=router.tls.replace("tls/", "tcp/"))
    router.client("laptop", tls=True).close()


def _received(router: RobotRouter, key: str, senders: dict[str, zenoh.Session]) -> list[str]:
    """Which senders' puts on `key` a subscriber (the sim) receives."""
    got: list[str] = []
    listener = router.client("sim")
    listener.declare_subscriber(key, lambda s: got.append(s.payload.to_bytes().decode()))
    time.sleep(0.3)  # the declaration reaches the router
    for name, session in senders.items():
        session.put(key, name.encode())
    time.sleep(0.5)
    listener.close()
    return got


def test_only_the_planner_may_publish_actions_and_only_the_sim_frames(router):
    senders = {user: router.client(user, tls=user == "laptop") for user in USERS if user != "sim"}
    try:
        actions = _received(router, "lfg/r1/cmd/action", senders)
        frames = _received(router, "lfg/r1/sensors/frame", senders)
    finally:
        for session in senders.values():
            session.close()
    print(f"\nrobot router ACL: actions received from {actions}, frames from {frames} "
          f"(sent by {sorted(senders)})")
    assert actions == ["planner"]
    assert frames == []


def test_only_an_operator_may_ask_the_sim_for_an_episode(router):
    sim = router.client("sim")
    sim.declare_queryable("lfg/r1/sim/episode", lambda q: q.reply(q.key_expr, b"started"))
    time.sleep(0.3)
    answers = {}
    try:
        for user in ("planner", "perception", "operator", "laptop"):
            with router.client(user, tls=user == "laptop") as asker:
                replies = list(asker.get("lfg/r1/sim/episode", payload=b"go", timeout=1.0))
                answers[user] = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
    finally:
        sim.close()
    assert answers == {"planner": [], "perception": [], "operator": [b"started"], "laptop": [b"started"]}


@pytest.mark.timeout(300)
def test_a_whole_episode_runs_under_the_robot_routers_acl_with_each_service_its_own_user(router, tmp_path):
    """Every service can do its job with its own grants and nothing more: the episode ends as without an ACL."""
    service_env = {s: {"LFG_ZENOH_USER": s, "LFG_ZENOH_PASSWORD_FILE": str(router.folder / f"{s}-password")}
                   for s in ROBOT_SERVICES}
    stack = Stack.on_free_ports("acl1", log_dir=tmp_path, service_env=service_env,
                                credentials=("operator", router.passwords["operator"]))
    stack.router_endpoint = router.tcp
    with stack:
        stack.ensure(ROBOT_SERVICES, timeout_s=90)
        with router.client("operator") as session:
            _, result, _ = run_episode(session, "acl1", timeout_s=240, world="procedural", seed=3, max_steps=80)
    print(f"\nepisode under the ACL: {result.end_reason} after {result.steps} steps")
    assert result.steps > 1 and result.end_reason != "aborted"


def test_a_refused_login_is_named_as_one_in_the_services_error(router):
    """Issue: a service whose login the router refused said only "no Zenoh router"."""
    with pytest.raises(BusUnavailable, match=r"as user 'planner' .*refused the login"):
        open_session([router.tcp], timeout_s=1.5, credentials=("planner", "wrong"))
