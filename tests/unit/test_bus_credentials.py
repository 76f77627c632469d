"""The router login of every service: from a file or the environment, complete or refused at start."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from shared.config import BusSettings


def test_no_login_by_default(monkeypatch):
    assert BusSettings().credentials() is None


def test_the_password_is_read_from_its_file_and_never_shown(monkeypatch, tmp_path):
    secret = tmp_path / "planner-password"
    secret.write_text("s3cret-pw\n")
    monkeypatch.setenv("LFG_ZENOH_USER", "planner")
    monkeypatch.setenv("LFG_ZENOH_PASSWORD_FILE", str(secret))
    settings = BusSettings()
    assert settings.credentials() == ("planner", "s3cret-pw")
    monkeypatch.delenv("LFG_ZENOH_PASSWORD_FILE")
    monkeypatch.setenv("LFG_ZENOH_PASSWORD", "env-pw")
    settings = BusSettings()
    assert settings.credentials() == ("planner", "env-pw") and "env-pw" not in repr(settings)


@pytest.mark.parametrize("env, message", [
    ({"LFG_ZENOH_USER": "planner"}, "go together"),
    ({"LFG_ZENOH_PASSWORD": "pw"}, "go together"),
    ({"LFG_ZENOH_USER": "planner", "LFG_ZENOH_PASSWORD_FILE": "/nonexistent/pw"}, "no file /nonexistent/pw"),
])
def test_an_incomplete_login_stops_the_start(monkeypatch, env, message):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    with pytest.raises(ValidationError, match=message):
        BusSettings()
