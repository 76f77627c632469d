"""The compose file and router configs are checked here, since no Docker engine runs on our machines."""

from pathlib import Path

import pytest
import yaml
import zenoh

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


def test_every_service_folder_has_a_compose_service_that_runs_it(compose):
    for name in SERVICES:
        assert name in compose["services"], name
        assert compose["services"][name]["command"] == ["python", "-m", f"services.{name}"]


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
            assert variable in known, f"{name}: {variable} is not a setting"


def test_every_service_joins_the_sim_profile_with_a_router(compose):
    in_sim = {n for n, s in compose["services"].items() if "sim" in s.get("profiles", [])}
    assert set(SERVICES) <= in_sim
    assert "router" in in_sim


@pytest.mark.parametrize("name", ["router-local.json5", "router-robot.json5", "router-laptop.json5"])
def test_router_configs_are_valid_zenoh_configs(name):
    config = zenoh.Config.from_file(str(ROOT / "deploy" / name))
    assert '"router"' in config.get_json("mode")


def test_robot_router_lets_only_the_planner_publish_actions():
    config = zenoh.Config.from_file(str(ROOT / "deploy" / "router-robot.json5"))
    import json

    acl = json.loads(config.get_json("access_control"))
    assert acl["enabled"] is True
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    for policy in acl["policies"]:
        for rule_id in policy["rules"]:
            rule = rules[rule_id]
            if "lfg/*/cmd/action" in rule["key_exprs"] and rule["permission"] == "allow":
                users = {u for s in policy["subjects"] for u in subjects[s]["usernames"]}
                assert users == {"planner"}
    denied = {u for p in acl["policies"] for r in p["rules"] if rules[r]["permission"] == "deny"
              for s in p["subjects"] for u in subjects[s]["usernames"]}
    assert {"sim", "perception", "mapping", "llm"} <= denied
