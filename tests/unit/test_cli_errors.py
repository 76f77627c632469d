"""The lfg command's errors: one line that names the command and what went wrong; the traceback on --debug."""

from __future__ import annotations

import subprocess
import sys


def run_lfg(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], capture_output=True, text=True, timeout=120)


def test_an_error_is_one_line_and_debug_shows_the_traceback(tmp_path):
    torn = tmp_path / "torn.json"
    torn.write_text('{"rooms": [')
    done = run_lfg("house", "show", str(torn), "--out", str(tmp_path / "house.png"))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]
    assert done.stderr.startswith("lfg house: HouseFormatError:") and "not valid JSON" in done.stderr
    debug = run_lfg("--debug", "house", "show", str(torn), "--out", str(tmp_path / "house.png"))
    assert debug.returncode != 0 and "Traceback" in debug.stderr
