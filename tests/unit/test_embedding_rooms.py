"""The embedding scorer's rooms mode (the default): is this the room where a <goal> is?"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from services.llm.prompts import ClusterDescription
from services.llm.scorer import ClusterScorer
from shared.embedding import (
    CALIBRATION,
    MODE_VARIABLE,
    ROOM_TYPES,
    EmbeddingScorer,
    calibrated_probability,
    checked_embedding_settings,
    place_sentence,
    scoring_mode,
)

BATHROOM = ["bathtub", "sink", "towel"]
KITCHEN = ["oven", "refrigerator", "sink"]
BEDROOM = ["nightstand", "wardrobe"]


@pytest.fixture(scope="module")
def scorer() -> EmbeddingScorer:
    return EmbeddingScorer(mode="rooms")


def test_a_cluster_of_bathroom_things_scores_above_a_cluster_of_kitchen_things_for_a_toilet(scorer):
    result = scorer.score("toilet", [KITCHEN, BATHROOM])
    assert result.room_match[1] > result.room_match[0]
    assert result.pos[1] > result.pos[0] and result.neg[1] < result.neg[0]


@pytest.mark.parametrize("goal, right, wrong", [
    ("bed", BEDROOM, KITCHEN),
    ("toilet", ["shower", "towel"], ["bed", "nightstand"]),
    ("tv", ["couch", "coffee table"], ["washing machine", "dryer"]),
    ("chair", ["dining table"], ["bathtub", "towel"]),
])
def test_each_goal_prefers_the_room_it_is_found_in(scorer, goal, right, wrong):
    result = scorer.score(goal, [wrong, right])
    assert result.pos[1] > result.pos[0]


def test_pos_and_neg_lie_in_0_1_and_neg_is_the_complement(scorer):
    clusters = [BATHROOM, KITCHEN, BEDROOM, ["couch", "tv"], ["chair", "dining table", "vase"], []]
    result = scorer.score("couch", clusters)
    assert all(0.0 < p < 1.0 for p in result.pos)
    assert result.neg == pytest.approx([1.0 - p for p in result.pos])
    assert result.pos[-1] == min(result.pos)  # a cluster without labels has the least evidence possible
    assert result.room_match[-1] == 0.0 and result.similarity[-1] == -1.0


def test_same_input_same_scores_whatever_else_is_asked_and_in_any_label_order(scorer):
    first = scorer.score("bed", [BEDROOM, KITCHEN])
    second = scorer.score("bed", [BEDROOM, KITCHEN])
    assert (second.pos, second.neg, second.similarity, second.room_match) == \
        (first.pos, first.neg, first.similarity, first.room_match)
    again = scorer.score("bed", [["sofa"], list(reversed(KITCHEN)), BATHROOM, ["wardrobe", "nightstand", "wardrobe"]])
    assert again.pos[1] == first.pos[1] and again.pos[3] == first.pos[0]  # a cluster's score is its own
    fresh = EmbeddingScorer(mode="rooms", cache_size=4)  # nothing cached: every string embedded anew
    assert fresh.score("bed", [BEDROOM, KITCHEN]).pos == first.pos


def test_the_calibration_is_monotone_in_both_kinds_of_evidence():
    match = np.linspace(0.0, 1.0, 11)
    assert np.all(np.diff(calibrated_probability(match, np.full(11, 0.5))) > 0)
    assert np.all(np.diff(calibrated_probability(np.full(11, 0.2), np.linspace(-1.0, 1.0, 11))) > 0)
    extremes = calibrated_probability(np.array([0.0, 1.0]), np.array([-1.0, 1.0]))
    assert 0.0 < extremes[0] < 0.05 and 0.95 < extremes[1] < 1.0
    a, b, _ = CALIBRATION
    assert a > 0 and b > 0


def test_a_cluster_is_described_as_a_room_with_its_distinct_labels_sorted():
    assert place_sentence(["sink", "oven", "armchair", "sink"]) == "a room with an armchair, an oven and a sink"
    assert place_sentence(["toilet"]) == "a room with a toilet"
    assert place_sentence([]) is None and place_sentence([" "]) is None


def test_room_distributions_know_the_obvious_rooms(scorer):
    for labels, room in ((["toilet"], "bathroom"), (["bed"], "bedroom"), (KITCHEN, "kitchen"),
                         (["washing machine"], "laundry room")):
        p = scorer.room_distribution(place_sentence(labels))
        assert p.sum() == pytest.approx(1.0) and ROOM_TYPES[int(np.argmax(p))] == room


def test_the_mode_is_a_setting_checked_at_start(monkeypatch):
    monkeypatch.delenv(MODE_VARIABLE, raising=False)
    assert scoring_mode() == "rooms"
    monkeypatch.setenv(MODE_VARIABLE, "labels")
    assert scoring_mode() == "labels"
    monkeypatch.setenv(MODE_VARIABLE, "moods")
    with pytest.raises(ValueError, match="mode\n  Input should be 'rooms' or 'labels'"):
        checked_embedding_settings()
    with pytest.raises(ValueError, match="mode"):
        EmbeddingScorer(mode="moods")


def test_the_llm_service_embedding_variant_answers_with_the_rooms_scores(scorer):
    clusters = [ClusterDescription("k", tuple(KITCHEN)), ClusterDescription("b", tuple(sorted(BATHROOM)))]
    result = asyncio.run(ClusterScorer("embedding", None, scorer.model_name, embedder=scorer).score("toilet", clusters))
    direct = scorer.score("toilet", [KITCHEN, BATHROOM])
    assert result.keys == ["k", "b"] and result.pos == direct.pos and result.neg == direct.neg
    assert scorer.describe()["mode"] == "rooms"
