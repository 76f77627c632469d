"""The planner's score book (services/planner/scorebook.py): language scores by cluster content, their blend."""

from __future__ import annotations

import math

import pytest

from services.planner.scorebook import MAX_EMBEDDED_LABELS, ScoreBook
from shared.messages import ClusterInfo, Clusters, ClusterScore, Scores

ENVELOPE = {"robot_id": "t1", "seq": 0, "stamp_s": 0.0, "episode_id": "e1", "frame_id": 0}


def _clusters(*rows: tuple[str, tuple[str, ...], float, float], goal: str | None = "bed") -> Clusters:
    """Clusters of (key, labels, centre x, centre y) rows."""
    infos = [ClusterInfo(id=i, key=key, labels=list(labels), center_x_m=x_m, center_y_m=y_m, instance_count=1)
             for i, (key, labels, x_m, y_m) in enumerate(rows)]
    return Clusters(**ENVELOPE, goal_category=goal, threshold_m=1.0, clusters=infos)


def _answer(set_key: str, *scores: tuple[str, float, float], requests: int = 2, tokens: int = 100) -> Scores:
    return Scores(**ENVELOPE, goal_category="bed", variant="lfg", set_key=set_key,
                  scores=[ClusterScore(key=k, pos=p, neg=n) for k, p, n in scores],
                  llm_requests=requests, llm_tokens=tokens)


BEDROOM = ("bedroom", ("lamp", "wardrobe"), 1.0, 2.0)
KITCHEN = ("kitchen", ("oven", "sink"), 4.0, 0.5)


def test_llm_scores_are_matched_to_clusters_by_key_and_the_rest_stay_unscored():
    book = ScoreBook()
    book.take(_answer("s1", ("bedroom", 0.8, 0.1)))
    scores = book.cluster_scores(_clusters(KITCHEN, BEDROOM), llm_weight=1.0)
    assert scores.centers.tolist() == [[4.0, 0.5], [1.0, 2.0]]
    assert math.isnan(scores.pos[0]) and math.isnan(scores.neg[0])
    assert (scores.pos[1], scores.neg[1]) == (0.8, 0.1)


def test_a_blend_with_llm_weight_one_half_averages_the_llm_and_embedding_scores():
    book = ScoreBook(scores={"bedroom": (1.0, 0.0)}, local_scores={"bedroom": (0.2, 0.6), "kitchen": (0.3, 0.4)})
    half = book.cluster_scores(_clusters(BEDROOM, KITCHEN), llm_weight=0.5)
    assert half.pos.tolist() == pytest.approx([0.6, 0.3]) and half.neg.tolist() == pytest.approx([0.3, 0.4])
    full = book.cluster_scores(_clusters(BEDROOM, KITCHEN), llm_weight=1.0)
    assert full.pos.tolist() == pytest.approx([1.0, 0.3]) and full.neg.tolist() == pytest.approx([0.0, 0.4])


def test_a_step_without_clusters_has_no_cluster_scores():
    scores = ScoreBook().cluster_scores(None, llm_weight=1.0)
    assert scores.centers.shape == (0, 2) and scores.pos.shape == scores.neg.shape == (0,)


def test_a_scores_wait_waits_only_for_new_cluster_sets():
    book = ScoreBook()
    seen = _clusters(BEDROOM, KITCHEN)
    assert book.awaits_scores(seen)
    book.take(_answer(seen.set_key()))
    assert not book.awaits_scores(seen)
    assert not book.awaits_scores(_clusters(("kitchen", ("oven",), 9.0, 9.0), ("bedroom", ("lamp",), 0.0, 0.0)))
    assert book.awaits_scores(_clusters(BEDROOM))  # another set of clusters
    assert not book.awaits_scores(_clusters())  # nothing to score
    assert not book.awaits_scores(_clusters(BEDROOM, goal=None))  # no goal to score for
    assert not book.awaits_scores(None)


def test_answers_add_up_their_requests_and_tokens_and_later_scores_replace_earlier_ones():
    book = ScoreBook()
    book.take(_answer("s1", ("bedroom", 0.8, 0.1), requests=20, tokens=9000))
    book.take(_answer("s2", ("bedroom", 0.4, 0.2), requests=10, tokens=1000))
    assert book.scores == {"bedroom": (0.4, 0.2)} and book.answered_sets == {"s1", "s2"}
    assert (book.llm_requests, book.llm_tokens) == (30, 10000)


def test_the_embedding_scorer_is_asked_once_per_set_with_one_entry_per_key():
    book = ScoreBook()
    many = tuple(f"label{i:02d}" for i in range(12, 0, -1))
    clusters = _clusters(KITCHEN, ("bedroom", many, 0.0, 0.0), ("bedroom", many, 3.0, 3.0))
    request = book.embedding_request(clusters)
    assert request.set_key == clusters.set_key() and request.goal == "bed"
    assert request.keys == ["bedroom", "kitchen"]
    assert request.labels == [sorted(many)[:MAX_EMBEDDED_LABELS], ["oven", "sink"]]
    book.take_local(request, [0.7, 0.3], [0.2, 0.8])
    assert book.local_scores == {"bedroom": (0.7, 0.2), "kitchen": (0.3, 0.8)}
    assert book.embedding_request(clusters) is None
    assert book.embedding_request(_clusters()) is None and book.embedding_request(_clusters(KITCHEN, goal=None)) is None


def test_the_listing_names_each_keys_source_in_key_order_up_to_its_limit():
    book = ScoreBook(scores={"b": (1.0, 0.0), "c": (0.5, 0.5)}, local_scores={"a": (0.2, 0.6), "b": (0.0, 1.0)})
    rows = book.listing(llm_weight=0.5, limit=10)
    assert [(r["key"], r["source"]) for r in rows] == [("a", "embedding"), ("b", "both"), ("c", "llm")]
    assert (rows[1]["pos"], rows[1]["neg"]) == pytest.approx((0.5, 0.5))
    assert [r["key"] for r in book.listing(llm_weight=0.5, limit=2)] == ["a", "b"]


def test_the_episode_pools_every_scored_cluster_into_the_polls_agreement():
    book = ScoreBook()
    book.take(_answer("s1", ("a", 0.9, 0.1), ("b", 0.2, 0.8)))
    assert book.poll_agreement(1.0) == 0.0  # two clusters: no evidence yet
    # cluster b gained a label: its new key is one more answer of the same polls, which ran opposite again
    book.take(_answer("s2", ("a", 0.9, 0.1), ("b|lamp", 0.4, 0.6)))
    assert book.poll_agreement(1.0) == pytest.approx(1.0)
    clusters = _clusters(("a", ("lamp",), 0.0, 0.0), ("b|lamp", ("bed", "lamp"), 1.0, 0.0))
    assert book.cluster_scores(clusters, 1.0).agreement == pytest.approx(1.0)  # the planner's step gets it
    book.take(_answer("s3", ("c", 0.7, 0.9), ("d", 0.1, 0.0)))  # polls that favour the same cluster
    assert 0.0 <= book.poll_agreement(1.0) < 0.5
