"""The compose file and router configs are checked here, since no Docker engine runs on our machines."""

from pathlib import Path

import pytest
import yaml
import zenoh

from lab.stack import BRIDGE_SERVICES
from shared.config import DEFAULT_PORTS, ServiceSettings

ROOT = Path(__file__).resolve().parents[2]
SERVICES = sorted(p.name for p in (ROOT / "services").iterdir() if (p / "__main__.py").is_file())


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _known_env_names() -> set[str]:
    """Every setting of every service: the settings classes of shared.config and of the services' own modules."""
    import services.llm.settings  # noqa: F401 (the llm service's settings live beside its scorer table)

    names = set()
    for cls in ServiceSettings.__subclasses__():
        prefix = cls.model_config.get("env_prefix", "")
        names |= {f"{prefix}{field}".upper() for field in cls.model_fields}
    return names


def _robot_profile(compose: dict) -> dict[str, dict]:
    """The robot profile's services that run one of ours, by the service they run."""
    return {service["command"][2].removeprefix("services."): service for service in compose["services"].values()
            if service.get("profiles") == ["robot"] and service.get("command", [""])[0] == "python"}


def test_every_service_folder_has_a_compose_service_that_runs_it(compose):
    for name in SERVICES:
        assert name in compose["services"], name
        assert compose["services"][name]["command"] == ["python", "-m", f"services.{name}"]


def test_the_robot_profile_runs_the_bridge_instead_of_the_sim(compose):
    assert set(_robot_profile(compose)) == set(SERVICES) - {"sim", "llm", "console"}
    assert "ros2dds" in compose["services"] and compose["services"]["ros2dds"]["profiles"] == ["robot"]


def test_compose_ports_match_the_configured_defaults(compose):
    for name in SERVICES:
        service = compose["services"][name]
        port = DEFAULT_PORTS[name]
        assert service["environment"][f"LFG_{name.upper()}_HTTP_PORT"] == str(port)
        assert f"{port}:{port}" in service["ports"]


def test_compose_sets_only_settings_that_exist(compose):
    known = _known_env_names()
    for name, service in compose["services"].items():
        for variable in service.get("environment", {}):
            assert variable in known or not variable.startswith("LFG_"), f"{name}: {variable} is not a setting"


def test_every_service_but_the_bridge_joins_the_sim_profile_with_a_router(compose):
    in_sim = {n for n, s in compose["services"].items() if "sim" in s.get("profiles", [])}
    assert set(SERVICES) - set(BRIDGE_SERVICES) <= in_sim  # the console too: one machine shows its search
    assert "router" in in_sim


@pytest.mark.parametrize("name", ["router-local.json5", "router-robot.json5", "router-laptop.json5"])
def test_router_configs_are_valid_zenoh_configs(name):
    config = zenoh.Config.from_file(str(ROOT / "deploy" / name))
    assert '"router"' in config.get_json("mode")


def _acl() -> dict:
    import json

    return json.loads(zenoh.Config.from_file(str(ROOT / "deploy" / "router-robot.json5")).get_json("access_control"))


def _granted(acl: dict, message: str, key: str) -> set[str]:
    """Users an allow rule lets send `message` (ingress) on a key expression that intersects `key`."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    users = set()
    for policy in acl["policies"]:
        for rule in (rules[r] for r in policy["rules"]):
            if (rule["permission"] == "allow" and message in rule["messages"] and "ingress" in rule["flows"]
                    and any(zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key)) for k in rule["key_exprs"])):
                users |= {u for s in policy["subjects"] for u in subjects[s]["usernames"]}
    return users


def test_the_robot_router_denies_by_default_and_lets_only_the_planner_publish_actions():
    acl = _acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert _granted(acl, "put", "lfg/r1/cmd/action") == {"planner"}
    assert _granted(acl, "put", "lfg/r1/sensors/frame") == {"sim", "ros2"}
    assert _granted(acl, "put", "cmd_vel") == {"ros2"}
    assert _granted(acl, "put", "camera/color/image_raw") == {"ros2dds"}
    assert _granted(acl, "put", "lfg/r1/llm/scores") == {"llm", "laptop"}
    assert _granted(acl, "query", "lfg/r1/sim/episode") == {"laptop", "operator"}


def test_no_password_is_committed():
    for path in (ROOT / "deploy").glob("*.json5"):
        assert '"password"' not in path.read_text(), path.name


def test_each_robot_service_logs_in_as_its_own_user_with_a_password_from_a_secret(compose):
    acl_users = {u for s in _acl()["subjects"] for u in s["usernames"]}
    for name, service in _robot_profile(compose).items():
        env = service["environment"]
        assert env["LFG_ZENOH_USER"] == name and name in acl_users
        secret = service["secrets"][0]
        assert f"/run/secrets/{secret['target']}" == env["LFG_ZENOH_PASSWORD_FILE"]
        assert secret["source"] in compose["secrets"]
    for service in compose["services"].values():
        for secret in service.get("secrets", []):
            assert secret["source"] in compose["secrets"]


def test_the_laptop_router_gets_its_login_from_the_compose_file_as_a_valid_config(compose):
    command = compose["services"]["router-laptop"]["command"]
    key, value = command[command.index("--cfg") + 1].split(":", 1)
    config = zenoh.Config.from_file(str(ROOT / "deploy" / "router-laptop.json5"))
    config.insert_json5(key, value.replace("${LFG_ZENOH_LAPTOP_PASSWORD:-}", "pw"))
    assert '"laptop"' in config.get_json("transport/auth/usrpwd/user")
