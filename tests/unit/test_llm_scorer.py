"""Scoring cluster sets (services/llm/scorer.py) against a real, scripted HTTP model, and the cache."""

from __future__ import annotations

import asyncio

import pytest

from lab.scripted_llm import Script, ScriptedLLMServer
from services.llm.backends import OpenAIChatClient
from services.llm.cache import AnswerCache
from services.llm.prompts import PromptError, describe_clusters
from services.llm.scorer import ClusterScorer
from services.llm.scorers import SCORERS
from services.llm.scorers.base import SamplingSettings
from shared.messages import ClusterInfo

GOAL = "toilet"


def _clusters(*label_sets: tuple[str, ...]) -> list:
    infos = [ClusterInfo(id=i, key=", ".join(sorted(labels)), labels=sorted(labels), center_x_m=float(i),
                         center_y_m=0.0, instance_count=len(labels)) for i, labels in enumerate(label_sets)]
    return describe_clusters(infos)


# numbered by text: 1 = "bathtub, sink", 2 = "bed, dresser", 3 = "couch, tv"
CLUSTERS = _clusters(("sink", "bathtub"), ("bed", "dresser"), ("tv", "couch"))


def _by_polarity(positive: str, negative: str):
    def reply(messages: list[dict[str, str]]) -> str:
        return negative if "avoid" in messages[-1]["content"] else positive
    return reply


@pytest.fixture()
def server():
    with ScriptedLLMServer() as server:
        yield server


def _score(server: ScriptedLLMServer, variant: str, clusters=CLUSTERS, cache: AnswerCache | None = None,
           n_samples: int = 4, counts: dict | None = None, retries: int = 0, per_request: int = 1):
    async def run():
        client = OpenAIChatClient(server.base_url, "scripted", timeout_s=2.0, max_retries=retries, backoff_s=0.01)
        sampling = SamplingSettings(n_samples=n_samples, samples_per_request=per_request)
        scorer = ClusterScorer(variant, client, "scripted", sampling, cache=cache,
                               count_reply=lambda st: counts.__setitem__(st, counts.get(st, 0) + 1)
                               if counts is not None else None)
        try:
            return await scorer.score(GOAL, clusters)
        finally:
            await client.aclose()
    return asyncio.run(run())


def test_lfg_fractions_come_from_positive_and_negative_polls(server):
    replies = iter(["Reasoning: a bathroom.\nAnswer: 1", "Reasoning: bathroom\nAnswer: 1",
                    "Reasoning: maybe\nAnswer: 1, 2", "no idea"])
    server.script = Script(reply=lambda m: "Answer: 2, 3" if "avoid" in m[-1]["content"] else next(replies))
    counts: dict[str, int] = {}
    result = _score(server, "lfg", counts=counts)
    assert result.keys == ["bathtub, sink", "bed, dresser", "couch, tv"]
    assert result.pos == [0.75, 0.25, 0.0]  # the unparseable fourth sample names nothing
    assert result.neg == [0.0, 1.0, 1.0]
    assert result.requests == 8 and result.tokens > 0 and result.complete
    assert counts == {"ok": 7, "no_answer": 1}
    assert result.reasonings and result.reasonings[0].startswith("positive: ")


def test_each_sample_is_its_own_request_with_its_own_seed(server):
    server.script = Script(reply="Answer: 1")
    _score(server, "lfg", n_samples=3)
    seeds = sorted(r["seed"] for r in server.requests)
    assert seeds == [0, 1, 2, 1000, 1001, 1002]


def _by_seed(messages: list[dict[str, str]], seed: int) -> str:
    """A sample's answer depends on its own seed, as a real model's does (the scripted server passes it)."""
    names = ("1", "2", "3", "1, 2", "nothing sensible")
    side = 7 if "avoid" in messages[-1]["content"] else 0
    return f"Reasoning: sample {seed}.\nAnswer: {names[(seed + side) % len(names)]}"


def test_samples_asked_together_give_the_same_poll_for_fewer_requests_and_tokens(server):
    """Issue 50: n_s samples of a prompt in one request (n) instead of one request each."""
    server.script = Script(reply=_by_seed)
    alone = _score(server, "lfg", n_samples=10)
    together = _score(server, "lfg", n_samples=10, per_request=10)
    print(f"\nlfg at n_s = 10: {alone.requests} requests, {alone.tokens} tokens one sample a request; "
          f"{together.requests} and {together.tokens} all samples of a question in one; pos {together.pos}")
    assert (together.pos, together.neg) == (alone.pos, alone.neg) and len(set(alone.pos)) > 1
    assert (alone.requests, together.requests) == (20, 2) and together.tokens < alone.tokens / 3
    server.script = Script(reply=_by_seed, max_choices=3)  # a server that gives fewer choices than asked
    capped = _score(server, "lfg", n_samples=10, per_request=10)
    assert (capped.pos, capped.neg) == (alone.pos, alone.neg) and capped.requests == 8  # 3 + 3 + 3 + 1, twice


def test_rotated_samples_see_different_prompts_and_stay_one_a_request(server):
    server.script = Script(reply=_by_seed)
    assert _score(server, "lfg-rotated", n_samples=4, per_request=4).requests == 8


def test_only_positive_asks_no_negative_question_and_ask_asks_once(server):
    server.script = Script(reply=_by_polarity("Answer: 1", "Answer: 3"))
    only_pos = _score(server, "only-positive")
    assert only_pos.neg == [0.0, 0.0, 0.0] and only_pos.pos == [1.0, 0.0, 0.0]
    assert all("avoid" not in r["messages"][-1]["content"] for r in server.requests)
    server.requests.clear()
    ask = _score(server, "ask")
    assert ask.requests == 2 and ask.pos == [1.0, 0.0, 0.0] and ask.neg == [0.0, 0.0, 1.0]


def test_no_cot_variant_asks_for_a_short_answer_without_reasoning(server):
    server.script = Script(reply="Answer: 2")
    result = _score(server, "no-cot")
    assert result.pos == [0.0, 1.0, 0.0]
    assert all(r["max_tokens"] < 64 for r in server.requests)
    assert "Reasoning" not in server.requests[0]["messages"][2]["content"]


def _listed(messages: list[dict[str, str]]) -> list[str]:
    """The cluster texts of the real question, in the order shown."""
    lines = messages[-1]["content"].splitlines()
    return [line.split(". ", 1)[1] for line in lines if line[:1].isdigit() and ". " in line]


def test_rotated_lfg_spreads_a_vote_for_the_first_place_over_every_cluster(server):
    server.script = Script(reply="Answer: 1")  # a model that only ever picks the first-listed cluster
    assert _score(server, "lfg", n_samples=3).pos == [1.0, 0.0, 0.0]
    server.requests.clear()
    rotated = _score(server, "lfg-rotated", n_samples=3)
    assert rotated.pos == pytest.approx([1 / 3] * 3) and rotated.neg == pytest.approx([1 / 3] * 3)
    shown = [_listed(r["messages"])[0] for r in server.requests if "avoid" not in r["messages"][-1]["content"]]
    assert sorted(shown) == ["bathtub, sink", "bed, dresser", "couch, tv"]  # each cluster shown first once


@pytest.mark.parametrize("variant", ["lfg", "lfg-rotated"])
def test_an_empty_cluster_set_is_refused_with_a_prompt_error(server, variant):
    with pytest.raises(PromptError, match="no_clusters"):
        _score(server, variant, clusters=[])
    assert server.request_count == 0


def test_rotated_lfg_keeps_votes_that_follow_the_labels(server):
    def by_label(messages: list[dict[str, str]]) -> str:
        wanted = "bed, dresser" if "avoid" in messages[-1]["content"] else "bathtub, sink"
        return f"Reasoning: it is there.\nAnswer: {_listed(messages).index(wanted) + 1}"
    server.script = Script(reply=by_label)
    plain, rotated = _score(server, "lfg", n_samples=3), _score(server, "lfg-rotated", n_samples=3)
    assert plain.pos == rotated.pos == [1.0, 0.0, 0.0]
    assert plain.neg == rotated.neg == [0.0, 1.0, 0.0]
    # a kept reasoning numbers the clusters as they were shown: only unrotated samples supply them
    assert len(rotated.reasonings) == 2 and len(plain.reasonings) == 3


@pytest.mark.parametrize("reply", ["Answer: 99", "Answer: all of them", "", "I would look in the bathroom."])
def test_a_model_that_never_keeps_the_format_leaves_the_set_unscored(server, reply):
    server.script = Script(reply=reply)
    result = _score(server, "lfg")
    assert result.scored() == [] and result.unscored() == result.keys
    assert result.complete  # the model answered, badly: asking again would give the same


def test_an_unreachable_model_leaves_the_set_unscored_and_is_not_cached(server, tmp_path):
    server.script = Script(always_status=500)
    cache = AnswerCache(tmp_path / "cache.sqlite")
    result = _score(server, "lfg", cache=cache)
    assert result.unscored() == result.keys and not result.complete and result.requests == 0
    assert cache.size() == 0


def test_logprobs_variant_scores_each_cluster_by_p_yes(server):
    server.script = Script(yes_logprob=-0.5)
    result = _score(server, "logprobs")
    assert result.requests == len(CLUSTERS)
    assert all(r.get("logprobs") and r["max_tokens"] == 1 for r in server.requests)
    assert result.pos == pytest.approx([0.6065] * 3, abs=1e-3)
    assert [p + n for p, n in zip(result.pos, result.neg)] == pytest.approx([1.0] * 3)


def test_random_variant_needs_no_model_and_repeats_for_the_same_seed():
    scorer = ClusterScorer("random", None, "none", SamplingSettings(seed=3))
    first = asyncio.run(scorer.score(GOAL, CLUSTERS))
    again = asyncio.run(ClusterScorer("random", None, "none", SamplingSettings(seed=3)).score(GOAL, CLUSTERS))
    other = asyncio.run(ClusterScorer("random", None, "none", SamplingSettings(seed=4)).score(GOAL, CLUSTERS))
    assert first.pos == again.pos and first.neg == again.neg and first.pos != other.pos
    assert all(0.0 <= v <= 1.0 for v in first.pos + first.neg)


def test_cache_answers_the_same_set_again_without_asking_even_after_a_restart(server, tmp_path):
    server.script = Script(reply=_by_polarity("Answer: 1", "Answer: 3"))
    path = tmp_path / "cache.sqlite"
    first = _score(server, "lfg", cache=AnswerCache(path))
    asked = server.request_count
    # the same label sets under other keys and in another order, after a "restart" (a new cache object)
    again = _score(server, "lfg", clusters=_clusters(("couch", "tv"), ("bed", "dresser"), ("bathtub", "sink")),
                   cache=AnswerCache(path))
    assert server.request_count == asked
    assert again.cached and again.pos == first.pos and again.neg == first.neg
    # another goal or variant is another question
    _score(server, "only-positive", cache=AnswerCache(path))
    assert server.request_count > asked


def test_every_variant_of_the_paper_is_known():
    assert set(SCORERS) == {"lfg", "only-positive", "no-cot", "ask", "greedy", "random", "logprobs", "embedding",
                             "lfg-rotated"}
    with pytest.raises(ValueError, match="unknown variant"):
        ClusterScorer("oracle", None, "none")
    with pytest.raises(ValueError, match="needs a language model"):
        ClusterScorer("lfg", None, "none")
