"""Limits on what the sim reads (issue: a 52 MB house wedged it for minutes, a 100k-deep JSON ended in
"maximum recursion depth", a corrupt npz suggested allow_pickle, and any path a bus client named was opened)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.sim.gibson import GibsonMapError, load_gibson_world
from services.sim.house import MAX_FILE_BYTES, HouseFormatError, load_house
from services.sim.service import EpisodeRequestError, SimService
from shared.config import SimSettings
from shared.messages import EpisodeRequest


def test_a_house_file_larger_than_the_limit_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "huge.json"
    with path.open("wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)  # sparse: nothing to read, only a size
    started = time.perf_counter()
    with pytest.raises(HouseFormatError, match="more than a house or episodes file may be"):
        load_house(path)
    assert time.perf_counter() - started < 1.0


def test_deeply_nested_json_is_a_format_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(HouseFormatError, match="nested too deeply"):
        load_house(path)


@pytest.mark.parametrize("content", ["object array", "not a zip"])
def test_a_corrupt_or_pickled_npz_is_refused_in_one_line_without_unpickling(tmp_path, content):
    path = tmp_path / "Bad.npz"
    if content == "object array":
        np.savez(path, sem_map=np.array([{"a": 1}], dtype=object))
    else:
        path.write_bytes(b"PK\x03\x04 garbage" * 100)
    with pytest.raises(GibsonMapError, match="not a Gibson map npz of plain arrays") as caught:
        load_gibson_world(path)
    assert "allow_pickle" not in str(caught.value)


def test_the_sim_opens_house_files_only_inside_its_house_dirs(tmp_path):
    inside = tmp_path / "houses"
    inside.mkdir()
    sim = SimService(SimSettings(house_dirs=str(inside)))
    for house in (str(tmp_path / "secret.json"), "/etc/passwd", str(inside / ".." / "x.json")):
        request = EpisodeRequest(robot_id="r1", seq=1, stamp_s=time.time(), world="file", seed=0, house=house)
        with pytest.raises(EpisodeRequestError, match="outside LFG_SIM_HOUSE_DIRS"):
            sim.on_episode_request(request)
    request = EpisodeRequest(robot_id="r1", seq=1, stamp_s=time.time(), world="file", seed=0,
                             house=str(inside / "missing.json"))
    with pytest.raises(EpisodeRequestError, match="no house file"):  # inside, it may say what is wrong
        sim.on_episode_request(request)
