"""The live console in a real browser (Debian's chromium, driven by playwright) during a real episode: the page
shows the map, frontiers with their h(f), clusters with the model's pos/neg once the scores come, and the
path growing. The screenshot is saved under runs/console/ and checked by its pixels, not only by the DOM."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from lab.episode_client import start_episode
from lab.stack import CONSOLE, ROBOT_SERVICES, Stack
from shared.bus import open_session

from .probes import state

pytestmark = pytest.mark.integration

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
SCREENSHOT = Path(__file__).resolve().parents[2] / "runs" / "console" / "console-test.png"
# the page's colours (console.html), as the screenshot has them (RGB)
FREE, PATH, CHOSEN, CLUSTER = (235, 235, 235), (224, 64, 251), (255, 59, 59), (255, 159, 28)
ENV = {"LFG_SIM_MODE": "realtime", "LFG_SIM_REALTIME_RATE_HZ": "5", "LFG_PLANNER_POLICY": "lfg",
       "LFG_LLM_VARIANT": "embedding", "LFG_LLM_CACHE_PATH": ""}


def _pixels(png: bytes, colour: tuple[int, int, int], tolerance: int = 12) -> int:
    image = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return int((np.abs(image.astype(int) - colour).max(axis=2) <= tolerance).sum())


@pytest.mark.timeout(300)
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="needs Debian's chromium (.ci/run installs it)")
def test_the_console_shows_a_search_as_it_happens(tmp_path):
    from playwright.sync_api import sync_playwright

    with Stack.on_free_ports("console", log_dir=tmp_path, env=ENV) as stack:
        stack.ensure((*ROBOT_SERVICES, "llm", CONSOLE), timeout_s=120)
        session = open_session([stack.router_endpoint], timeout_s=10)
        url = f"http://127.0.0.1:{stack.http_ports[CONSOLE]}/?robot={stack.robot_id}"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
            page = browser.new_page(viewport={"width": 1200, "height": 760})
            page.goto(url)  # open before the episode starts: the page finds the robot when it appears
            # seed 1: a long search (some 300 steps, a minute at 5 Hz), so the path grows while the page is read
            start_episode(session, stack.robot_id, world="procedural", seed=1, max_steps=400)
            page.wait_for_selector("#frontiers li[data-h]", timeout=60_000)
            frontier = page.locator("#frontiers li[data-h]").first.inner_text(timeout=1_000)
            page.wait_for_selector("#clusters li[data-pos]", timeout=90_000)  # the scores have come
            cluster = page.locator("#clusters li[data-pos]").first.inner_text(timeout=1_000)
            page.wait_for_function("Number(document.getElementById('path').dataset.points) >= 2",
                                   timeout=60_000)  # past the first turn on the spot
            points_before = int(page.get_attribute("#path", "data-points"))
            time.sleep(3.0)
            points_after = int(page.get_attribute("#path", "data-points"))
            SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(SCREENSHOT))
            map_png = page.locator("#map").screenshot()
            camera_png = page.locator("#camera").screenshot()
            browser.close()
        console = state(stack, CONSOLE)
        session.close()
    counts = {name: _pixels(map_png, colour) for name, colour in
              (("free", FREE), ("path", PATH), ("chosen", CHOSEN), ("cluster", CLUSTER))}
    camera_colours = len(np.unique(cv2.imdecode(np.frombuffer(camera_png, np.uint8), cv2.IMREAD_COLOR)
                                   .reshape(-1, 3), axis=0))
    print(f"\nconsole: path {points_before} -> {points_after} points in 3 s; best frontier '{frontier}'; "
          f"cluster '{cluster}'; map pixels {counts}; {camera_colours} colours in the camera view; "
          f"{console['versions']} views; screenshot {SCREENSHOT}")
    assert points_after > points_before > 0
    assert counts["free"] > 5000 and counts["path"] > 20 and counts["chosen"] > 10 and counts["cluster"] > 10
    assert camera_colours > 50
