"""Reading sampled replies, poll fractions and yes/no probabilities (services/llm/parsing.py)."""

from __future__ import annotations

import math

import pytest

from services.llm.parsing import (
    MAX_REASONING_CHARS,
    TOO_LARGE,
    ParsedReply,
    ReplyStatus,
    parse_reply,
    poll_fractions,
    unrotated,
    yes_probability,
)

# Replies in the style the models produce: a capable one, and the drift a small one shows.
WELL_FORMED = """Reasoning: Cluster 1 has a sink, a bathtub and a towel, which is a bathroom, and toilets are
almost always in bathrooms. Cluster 2 is a bedroom and cluster 3 a kitchen.
Answer: 1"""

MARKDOWN = """**Reasoning:** The bathtub in cluster 1 and the mirror in cluster 3 both point to a bathroom.

**Answer:** 1, 3"""

EXTRA_TEXT_AFTER = """Reasoning: A toilet is found in a bathroom, so cluster 2 is the place to go.
Answer: 2
I hope this helps! Let me know if you need anything else, for example about cluster 3."""

CHATTY_SMALL_MODEL = """Sure! Here is my reasoning.
The kitchen (cluster 4) has a fridge. The robot should look in cluster 2 and cluster 3.
Final Answer: cluster 2 and #3"""

OUT_OF_RANGE = """Reasoning: The bathroom is probably cluster 99.
Answer: 99"""

EVERYTHING = """Reasoning: The toilet could be anywhere.
Answer: all of them"""

NO_ANSWER_LINE = """The toilet is usually in the bathroom. I think the robot should go to the second cluster,
because it has a sink and a bathtub."""

TWO_ANSWER_LINES = """Reasoning: At first I thought cluster 1.
Answer: 1
Wait, cluster 1 is a kitchen. The sink in cluster 3 is next to a bathtub.
Answer: 3"""

ANSWER_ON_THE_NEXT_LINE = """Reasoning: Cluster 2 is the bathroom.
Answer:

2"""


@pytest.mark.parametrize("reply, chosen, status", [
    (WELL_FORMED, {1}, ReplyStatus.OK),
    (MARKDOWN, {1, 3}, ReplyStatus.OK),
    (EXTRA_TEXT_AFTER, {2}, ReplyStatus.OK),
    (CHATTY_SMALL_MODEL, {2, 3}, ReplyStatus.OK),
    (OUT_OF_RANGE, set(), ReplyStatus.OUT_OF_RANGE),
    (EVERYTHING, set(), ReplyStatus.NO_NUMBER),
    (NO_ANSWER_LINE, set(), ReplyStatus.NO_ANSWER),
    (TWO_ANSWER_LINES, {3}, ReplyStatus.OK),
    (ANSWER_ON_THE_NEXT_LINE, {2}, ReplyStatus.OK),
])
def test_recorded_style_replies(reply: str, chosen: set[int], status: ReplyStatus) -> None:
    parsed = parse_reply(reply, 4)
    assert parsed.chosen == frozenset(chosen)
    assert parsed.status is status


@pytest.mark.parametrize("answer_line, chosen", [
    ("Answer: 3", {3}),
    ("answer: 3", {3}),
    ("ANSWER:3", {3}),
    ("**Answer:** 1, 2", {1, 2}),
    ("**Answer**: 1, 2", {1, 2}),
    ("_Answer_: 4", {4}),
    ("answer - 2", {2}),
    ("Final Answer: 4", {4}),
    ("Answer: cluster 3", {3}),
    ("Answer: #3", {3}),
    ("Answer: 3 and 5", {3, 5}),
    ("Answer: 1,2", {1, 2}),
    ("Answer: [1, 2]", {1, 2}),
    ("Answer: 2.", {2}),
    ("Answer: 02", {2}),
    ("Answer: 2, 2, 3", {2, 3}),
    ("Answer: 2.5, 4", {4}),
    ("Reasoning: it is a bathroom. Answer: 1", {1}),
])
def test_answer_line_forms(answer_line: str, chosen: set[int]) -> None:
    parsed = parse_reply(answer_line, 5)
    assert parsed.status is ReplyStatus.OK
    assert parsed.chosen == frozenset(chosen)
    assert parsed.dropped == ()


@pytest.mark.parametrize("answer_line", ["Answer:", "Answer:   ", "Answer: none", "Answer: None.", "Answer: n/a",
                                         "Answer: N/A", "Answer: -", "Answer: no suitable cluster",
                                         "Answer: nothing fits", "**Answer:** **", "Answer: []"])
def test_an_answer_naming_nothing_is_blank_and_still_a_vote(answer_line: str) -> None:
    parsed = parse_reply(f"Reasoning: no cluster looks right.\n{answer_line}", 3)
    assert parsed.status is ReplyStatus.BLANK
    assert parsed.chosen == frozenset()
    assert parsed.usable


@pytest.mark.parametrize("answer_line", ["Answer: all of them", "Answer: the kitchen", "Answer: 1.5",
                                         "Answer: nowhere obvious"])
def test_an_answer_without_a_number_is_not_usable(answer_line: str) -> None:
    parsed = parse_reply(answer_line, 3)
    assert parsed.status is ReplyStatus.NO_NUMBER
    assert parsed.chosen == frozenset()
    assert not parsed.usable


def test_out_of_range_numbers_are_dropped_and_valid_ones_kept() -> None:
    parsed = parse_reply("Answer: 0, 2, 7, 2", 3)
    assert parsed.status is ReplyStatus.OUT_OF_RANGE
    assert parsed.chosen == frozenset({2})
    assert parsed.dropped == (0, 7)
    assert parsed.usable


def test_huge_numbers_are_out_of_range_without_being_converted() -> None:
    parsed = parse_reply("Answer: " + "9" * 6000 + ", 12345, 1", 3)
    assert parsed.status is ReplyStatus.OUT_OF_RANGE
    assert parsed.chosen == frozenset({1})
    assert parsed.dropped == (TOO_LARGE,)
    assert parse_reply("Answer: 10000", 3).dropped == (10_000,)


def test_with_no_clusters_every_number_is_out_of_range() -> None:
    parsed = parse_reply("Answer: 1", 0)
    assert parsed.status is ReplyStatus.OUT_OF_RANGE and parsed.chosen == frozenset()


@pytest.mark.parametrize("reply", [None, "", "   ", "\n\n\t"])
def test_an_empty_reply_is_empty(reply: str | None) -> None:
    parsed = parse_reply(reply, 3)
    assert parsed.status is ReplyStatus.EMPTY
    assert parsed.chosen == frozenset() and parsed.reasoning == ""
    assert not parsed.usable


def test_full_width_replies_are_folded_and_only_ascii_digits_count() -> None:
    assert parse_reply("Ａｎｓｗｅｒ： ３", 4).chosen == frozenset({3})
    assert parse_reply("Answer: ١٢", 4).status is ReplyStatus.NO_NUMBER


def test_words_containing_answer_are_not_markers() -> None:
    assert parse_reply("I answered: 2", 3).status is ReplyStatus.NO_ANSWER
    assert parse_reply("The robot should search cluster 2.", 3).status is ReplyStatus.NO_ANSWER


def test_the_last_answer_line_wins_even_when_it_is_blank() -> None:
    parsed = parse_reply("Answer: 1\nOn second thought nothing fits.\nAnswer: none", 3)
    assert parsed.status is ReplyStatus.BLANK and parsed.chosen == frozenset()


def test_reasoning_is_the_text_after_its_marker_up_to_the_answer_line() -> None:
    parsed = parse_reply(TWO_ANSWER_LINES, 4)
    assert parsed.reasoning.startswith("At first I thought cluster 1.")
    assert parsed.reasoning.endswith("next to a bathtub.")
    assert "Answer: 3" not in parsed.reasoning
    assert parse_reply(MARKDOWN, 4).reasoning == (
        "The bathtub in cluster 1 and the mirror in cluster 3 both point to a bathroom.")
    assert parse_reply(EXTRA_TEXT_AFTER, 4).reasoning == (
        "A toilet is found in a bathroom, so cluster 2 is the place to go.")


def test_without_a_reasoning_marker_the_text_before_the_answer_is_the_reasoning() -> None:
    parsed = parse_reply(CHATTY_SMALL_MODEL, 4)
    assert parsed.reasoning.startswith("Sure! Here is my reasoning.")
    assert parsed.reasoning.endswith("cluster 2 and cluster 3.")
    assert parse_reply(NO_ANSWER_LINE, 4).reasoning == NO_ANSWER_LINE.strip()
    assert parse_reply("Answer: 2", 4).reasoning == ""


def test_reasoning_is_bounded() -> None:
    parsed = parse_reply("Reasoning: " + "the bathroom is near " * 200 + "\nAnswer: 1", 2)
    assert 0 < len(parsed.reasoning) <= MAX_REASONING_CHARS
    assert parsed.reasoning.startswith("the bathroom is near")
    unanswered = parse_reply("x" * 5000, 2)
    assert len(unanswered.reasoning) == MAX_REASONING_CHARS


@pytest.mark.parametrize("junk", ["Answer: \x00\x1b[2J", "Answer:" * 500, "Ａｎｓｗｅｒ： ３",
                                  "answer" * 1000, "\u2028Answer: 1\u2029", "Answer: ١٢", "🤖 Answer: 🚽",
                                  "Answer: 1e5", "Answer: -1", "Answer: " + ", ".join(map(str, range(20000)))])
def test_parsing_never_raises_on_odd_text(junk: str) -> None:
    parsed = parse_reply(junk, 3)
    assert isinstance(parsed, ParsedReply)
    assert parsed.chosen <= {1, 2, 3}
    assert len(parsed.reasoning) <= MAX_REASONING_CHARS


def test_a_bad_cluster_count_is_a_caller_error() -> None:
    with pytest.raises(ValueError):
        parse_reply("Answer: 1", -1)


# --- unrotated ------------------------------------------------------------------------------------


@pytest.mark.parametrize(("shift", "named", "expected"), [
    (0, {1, 3}, {1, 3}),
    (1, {1}, {2}),       # shown 2, 3, 4, 1: place 1 is cluster 2
    (1, {4}, {1}),       # and place 4 wraps round to cluster 1
    (3, {1, 2}, {4, 1}),
])
def test_unrotated_maps_places_of_a_rotated_list_back_to_clusters(shift, named, expected):
    reply = ParsedReply(frozenset(named), ReplyStatus.OK, "why")
    back = unrotated(reply, shift, 4)
    assert back.chosen == frozenset(expected)
    assert (back.status, back.reasoning) == (reply.status, reply.reasoning)


def test_unrotated_moves_only_valid_numbers_and_keeps_what_was_dropped():
    reply = ParsedReply(frozenset({2}), ReplyStatus.OUT_OF_RANGE, "", dropped=(9,))
    assert unrotated(reply, 2, 3).chosen == frozenset({1}) and unrotated(reply, 2, 3).dropped == (9,)


# --- poll_fractions -----------------------------------------------------------------------------


def test_fractions_count_every_sample_including_unusable_ones() -> None:
    replies = ([parse_reply("Reasoning: bathroom.\nAnswer: 1", 3)] * 6
               + [parse_reply("**Answer:** 2", 3)] * 3
               + [parse_reply("I am not sure where to look.", 3)])
    assert poll_fractions(replies, 3) == pytest.approx([0.6, 0.3, 0.0])


def test_a_sample_naming_several_clusters_counts_for_each() -> None:
    replies = [parse_reply("Answer: 1, 2", 2), parse_reply("Answer: 2", 2), parse_reply("Answer:", 2),
               parse_reply("Answer: 2, 9", 2)]
    assert poll_fractions(replies, 2) == pytest.approx([0.25, 0.75])


def test_no_replies_is_an_error_for_the_caller_to_handle() -> None:
    with pytest.raises(ValueError):
        poll_fractions([], 3)


def test_numbers_beyond_the_cluster_count_are_not_counted() -> None:
    replies = [ParsedReply(frozenset({1, 5}), ReplyStatus.OK, "")]
    assert poll_fractions(replies, 2) == [1.0, 0.0]


# --- yes_probability ----------------------------------------------------------------------------


def test_yes_probability_normalises_over_yes_and_no() -> None:
    candidates = [{"token": "Yes", "logprob": math.log(0.6)}, {"token": "No", "logprob": math.log(0.2)},
                  {"token": "Maybe", "logprob": math.log(0.1)}]
    assert yes_probability(candidates) == pytest.approx(0.75)


def test_token_variants_of_yes_and_no_add_up() -> None:
    candidates = [{"token": "Yes", "logprob": math.log(0.3)}, {"token": " yes", "logprob": math.log(0.1)},
                  {"token": "ĠYES", "logprob": math.log(0.1)}, {"token": "▁No", "logprob": math.log(0.3)},
                  {"token": "no\n", "logprob": math.log(0.2)}]
    assert yes_probability(candidates) == pytest.approx(0.5)


def test_only_one_side_present_gives_certainty() -> None:
    assert yes_probability([{"token": " Yes", "logprob": -3.0}]) == 1.0
    assert yes_probability([{"token": "No", "logprob": -0.1}, {"token": "Maybe", "logprob": -2.0}]) == 0.0


@pytest.mark.parametrize("candidates", [
    [],
    [{"token": "Maybe", "logprob": -0.1}, {"token": "Yeah", "logprob": -1.0}, {"token": "Now", "logprob": -2.0}],
    [{"token": "Yes", "logprob": float("-inf")}, {"token": "No", "logprob": float("nan")}],
])
def test_neither_yes_nor_no_gives_none(candidates: list[dict]) -> None:
    assert yes_probability(candidates) is None


def test_non_finite_and_malformed_candidates_are_ignored() -> None:
    candidates = [{"token": "Yes", "logprob": float("-inf")}, {"token": "Yes", "logprob": math.log(0.2)},
                  {"token": "No", "logprob": math.log(0.2)}, {"token": "No", "logprob": float("inf")},
                  {"token": "No"}, {"logprob": -0.1}, {"token": None, "logprob": -0.1}, "No",
                  {"token": "No", "logprob": "-0.1"}, {"token": "No", "logprob": True}]
    assert yes_probability(candidates) == pytest.approx(0.5)


def test_very_unlikely_candidates_do_not_underflow() -> None:
    candidates = [{"token": "Yes", "logprob": -800.0}, {"token": "No", "logprob": -801.0}]
    assert yes_probability(candidates) == pytest.approx(1.0 / (1.0 + math.exp(-1.0)))
    far_apart = [{"token": "Yes", "logprob": -1000.0}, {"token": "No", "logprob": -0.01}]
    assert yes_probability(far_apart) == pytest.approx(0.0, abs=1e-300)


def test_an_answer_naming_only_clusters_that_do_not_exist_is_not_a_vote() -> None:
    assert not parse_reply("Answer: 99", 3).usable
    partly = parse_reply("Answer: 2, 9", 3)
    assert partly.status is ReplyStatus.OUT_OF_RANGE and partly.usable and partly.chosen == frozenset({2})
