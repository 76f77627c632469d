"""Score AUC on cluster sets no path chose (lab/eval/replay.py): every object of a house, clustered."""

from __future__ import annotations

import pytest

from lab.eval.jobs import EvalError, parse_methods
from lab.eval.replay import replay_auc, replay_rows, replay_sets
from services.sim.generator import generate_house
from services.sim.world import world_from_house
from shared.config import SimSettings


@pytest.fixture(scope="module")
def sets():
    camera = SimSettings().camera()
    found = []
    for seed in range(3):
        house = generate_house(seed)
        found += replay_sets(house.name, world_from_house(house), 3.0, camera)
    return found


def test_a_set_holds_the_house_s_other_objects_and_both_kinds_of_cluster(sets):
    assert {s.house for s in sets} == {"gen-0", "gen-1", "gen-2"}
    for replay in sets:
        assert all(replay.goal not in c.labels for c in replay.clusters)
        assert len(replay.truth) == len(replay.clusters)
    assert any(0 < s.truth.sum() < len(s.truth) for s in sets)


def test_the_oracles_rank_as_they_were_built(sets):
    figures = replay_auc(parse_methods("oracle,anti-oracle,random"), sets)
    assert figures["oracle"]["score_auc"]["mean"] == 1.0
    assert figures["anti-oracle"]["score_auc"]["mean"] < 0.4
    assert 0.3 < figures["random"]["score_auc"]["mean"] < 0.7


def test_rows_carry_an_audit_per_set_and_a_chat_model_is_refused(sets):
    rows = replay_rows(parse_methods("random")[0], sets)
    assert len(rows) == len(sets) and all(len(r["score_audit"]) == len(s.clusters) for r, s in zip(rows, sets))
    with pytest.raises(EvalError, match="needs a chat model"):
        replay_rows(parse_methods("lfg")[0], sets)
    with pytest.raises(EvalError, match="publishes no scores"):
        replay_rows(parse_methods("fbe")[0], sets)
