"""The scorer and world tables are the one place a scorer or a world is named: the settings, the method table,
the reports and the benchmark's episode lists all follow them."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest
from pydantic import ValidationError

from lab.eval.jobs import EvalError, episode_jobs
from lab.methods import ABLATION_METHODS, METHODS, ORACLES, TABLE1_METHODS
from services.llm.prompts import describe_clusters
from services.llm.scorer import ClusterScorer
from services.llm.scorers import SCORERS
from services.llm.scorers.base import SamplingSettings, ScoringTools
from services.llm.settings import LlmSettings
from services.sim.service import EpisodeRequestError, SimService
from services.sim.worlds import WORLDS, WorldRequestError, load_world, seeded
from shared.config import SimSettings
from shared.messages import ClusterInfo, EpisodeRequest, decode, encode


def test_every_scorer_of_the_table_is_a_method_and_a_valid_setting():
    for name, row in SCORERS.items():
        assert METHODS[name].variant == name and METHODS[name].policy == row.policy
        assert LlmSettings(variant=name, backend="openai", base_url="http://127.0.0.1:9/v1", model="m").variant == name


def test_a_variant_outside_the_table_is_refused_with_the_known_ones():
    with pytest.raises(ValidationError, match="unknown variant 'oracle'; known: greedy, lfg"):
        LlmSettings(variant="oracle")


def test_the_reports_tables_follow_the_rows():
    assert TABLE1_METHODS == ("fbe", "greedy", "lfg", "embedding", "hybrid", *ORACLES)
    assert ABLATION_METHODS == tuple(n for n, row in SCORERS.items() if row.table == "ablation")


def test_a_model_free_scorer_needs_no_client_and_answers_every_cluster():
    clusters = describe_clusters([ClusterInfo(id=0, key="bed", labels=["bed"], center_x_m=0.0, center_y_m=0.0,
                                              instance_count=1)])
    free = [name for name, row in SCORERS.items() if row.needs is None]
    assert free == ["random"]
    for name in free:
        result = asyncio.run(ClusterScorer(name, None, "ignored").score("bed", clusters))
        assert result.scored() and ClusterScorer(name, None, "ignored").model_name == "none"


def test_each_row_builds_its_scorer_from_the_tools():
    tools = ScoringTools(SamplingSettings(n_samples=7))
    for name, row in SCORERS.items():
        scorer = row.factory(tools)
        assert scorer.samples in (1, 7), name
    assert SCORERS["ask"].factory(tools).samples == 1 and SCORERS["lfg"].factory(tools).samples == 7


def test_only_the_generated_worlds_are_made_by_their_seed():
    assert [kind for kind in WORLDS if seeded(kind)] == ["procedural", "rich"]
    assert load_world("procedural", None, 3, Path(".")).name == load_world("procedural", None, 3, Path("x")).name
    assert load_world("rich", None, 3, Path(".")).name == "rich-3"


def test_an_unknown_world_is_refused_by_the_sim_and_the_benchmark(tmp_path):
    with pytest.raises(WorldRequestError, match="unknown world kind 'moon'; known: procedural, gibson, file"):
        load_world("moon", None, 0, tmp_path)
    request = decode(encode(EpisodeRequest(robot_id="r1", seq=1, stamp_s=time.time(), world="moon", seed=0)),
                     EpisodeRequest)
    with pytest.raises(EpisodeRequestError, match="unknown world kind 'moon'; known: procedural"):
        SimService(SimSettings()).on_episode_request(request)  # the wire takes the name, the sim's table not
    with pytest.raises(EvalError, match="unknown world kind 'moon'"):
        episode_jobs("moon", 1, 0, tmp_path)


def test_a_world_with_houses_lists_a_folder_in_a_stable_order(tmp_path):
    for name in ("b.json", "a.json", "a.episodes.json", "c.npz"):
        (tmp_path / name).write_text("{}")
    assert [Path(h).name for h in WORLDS["file"].houses(tmp_path)] == ["a.json", "b.json"]
    assert WORLDS["gibson"].houses(tmp_path) == ["c"]
    jobs = episode_jobs("file", 3, 0, tmp_path)
    assert [(Path(j.house).name, j.episode_index) for j in jobs] == [("a.json", 0), ("b.json", 0), ("a.json", 1)]
