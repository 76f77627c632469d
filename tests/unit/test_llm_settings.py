"""LLM and planner settings: validated at start, the API key never shown."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from lab.methods import METHODS, method
from services.llm.settings import LlmSettings
from shared.config import PlannerSettings


def test_openai_backend_without_endpoint_is_refused_at_start(monkeypatch):
    monkeypatch.setenv("LFG_LLM_BACKEND", "openai")
    with pytest.raises(ValidationError, match="LFG_LLM_BASE_URL and LFG_LLM_MODEL"):
        LlmSettings()
    monkeypatch.setenv("LFG_LLM_BASE_URL", "http://127.0.0.1:9/v1")
    monkeypatch.setenv("LFG_LLM_MODEL", "m")
    assert LlmSettings().backend == "openai"


def test_api_key_is_read_from_the_environment_but_never_shown(monkeypatch):
    monkeypatch.setenv("LFG_LLM_API_KEY", "sk-very-secret")
    settings = LlmSettings()
    assert settings.api_key.get_secret_value() == "sk-very-secret"
    assert "sk-very-secret" not in repr(settings) and "sk-very-secret" not in str(settings.model_dump())


def test_the_llm_scores_its_own_robot_unless_told_which_robots(monkeypatch):
    assert LlmSettings().allowed_robots("r7") == {"r7"}
    monkeypatch.setenv("LFG_LLM_ROBOTS", "r1, r2")
    assert LlmSettings().allowed_robots("r7") == {"r1", "r2"}
    monkeypatch.setenv("LFG_LLM_ROBOTS", "*")
    assert LlmSettings().allowed_robots("r7") is None
    monkeypatch.setenv("LFG_LLM_ROBOTS", "r1,lfg/*")
    with pytest.raises(ValidationError, match="LFG_LLM_ROBOTS robot id 'lfg/\\*'"):
        LlmSettings()


def test_empty_values_mean_off(monkeypatch):
    monkeypatch.setenv("LFG_LLM_CACHE_PATH", "")
    monkeypatch.setenv("LFG_LLM_API_KEY", "")
    settings = LlmSettings()
    assert settings.cache_path is None and settings.api_key is None


@pytest.mark.parametrize("name, value", [("LFG_LLM_VARIANT", "oracle"), ("LFG_LLM_N_SAMPLES", "0"),
                                         ("LFG_LLM_TEMPERATURE", "-1")])
def test_bad_llm_values_are_refused(monkeypatch, name, value):
    monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError):
        LlmSettings()


def test_each_method_names_a_planner_policy_and_at_most_one_scorer():
    assert method("fbe").variant is None and method("lfg").policy == "lfg" and method("greedy").policy == "greedy"
    for m in METHODS.values():
        assert m.policy in ("fbe", "lfg", "greedy")
    with pytest.raises(ValueError, match="unknown method"):
        method("oracle-free-lunch")


def test_planner_never_waits_for_scores_by_default():
    assert PlannerSettings().scores_wait_s == 0.0


def test_a_scores_wait_keeps_the_sim_from_giving_the_step_up():
    from lab.methods import scores_wait_env
    from shared.config import MappingSettings, SimSettings

    assert scores_wait_env(0) == {"LFG_PLANNER_SCORES_WAIT_S": "0"}
    env = scores_wait_env(300)
    assert env["LFG_PLANNER_SCORES_WAIT_S"] == "300"
    # the sim resends only after the planner's wait is over, so a slow model never ends the episode
    assert float(env["LFG_SIM_ACTION_TIMEOUT_S"]) > 300
    assert float(scores_wait_env(1)["LFG_SIM_ACTION_TIMEOUT_S"]) >= SimSettings().action_timeout_s
    # mapping waits longer for detections (a slow perception must not change the map), and the sim longer still
    assert float(env["LFG_MAPPING_DETECTIONS_WAIT_S"]) > MappingSettings().detections_wait_s
    assert float(env["LFG_SIM_ACTION_TIMEOUT_S"]) > 300 + float(env["LFG_MAPPING_DETECTIONS_WAIT_S"])
    assert float(scores_wait_env(1)["LFG_MAPPING_DETECTIONS_WAIT_S"]) == MappingSettings().detections_wait_s
