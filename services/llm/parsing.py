"""Reading the language model's replies: the ``Answer: i, j`` line and the yes/no log-probabilities.

Replies are sampled text, often from small models that drift from the requested format, so parsing
never raises on a string: every reply becomes a :class:`ParsedReply` whose ``status`` says what
was wrong, and the poller counts statuses by name. pos(c) and neg(c) of the paper's "Scoring
Subgoals" are the fractions of *all* samples naming cluster c; a reply that could not be read
names nothing, so it lowers every fraction rather than being silently skipped.
"""

from __future__ import annotations

import math
import re
import unicodedata
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from enum import Enum
from typing import Any

MAX_REASONING_CHARS = 400
MAX_CLUSTER_NUMBER = 10_000
# Stands for every number above MAX_CLUSTER_NUMBER in ``dropped`` (they are never converted exactly).
TOO_LARGE = MAX_CLUSTER_NUMBER + 1

# "Answer:", "**Answer:**", "answer - 2", "Final Answer: 4", "_Answer_:"; not "answered:".
_ANSWER_MARKER = re.compile(r"(?<![a-z0-9])(?:final[ \t]+)?answers?[*_]*[ \t]*[:\-\uff1a\u2013\u2014]", re.IGNORECASE)
_REASONING_MARKER = re.compile(r"(?<![a-z0-9])reasoning[*_]*[ \t]*[:\-\uff1a\u2013\u2014]", re.IGNORECASE)
# An integer that is not part of a decimal such as "2.5".
_INTEGER = re.compile(r"(?<![0-9.])([0-9]+)(?![0-9]|\.[0-9])")
# "none", "n/a", "no suitable cluster", "nothing fits": an answer that deliberately names nothing.
_NAMES_NOTHING = re.compile(r"^(?:none|nothing|null|nil|empty|n/?a|neither|not applicable|no)\b")
# A line holding only cluster numbers ("2, 4", "[1] and [3]"), for answers put below "Answer:".
_NUMBER_LIST_LINE = re.compile(r"(?:[0-9\s,;&#\[\]()*_.]|and|clusters?)+", re.IGNORECASE)
_EMPHASIS_AND_SPACE = " \t*_`"
_REASONING_TRIM = " \t\r\n*_`#"


class ReplyStatus(str, Enum):
    OK = "ok"                      # an answer line naming at least one valid cluster, nothing dropped
    BLANK = "blank"                # answer line present, names nothing on purpose
    NO_ANSWER = "no_answer"        # non-empty reply with no "Answer:" line
    EMPTY = "empty"                # empty or whitespace-only reply (or None)
    OUT_OF_RANGE = "out_of_range"  # some numbers outside 1..N (dropped; any valid ones are kept)
    NO_NUMBER = "no_number"        # answer text without any number, e.g. "all of them", "the kitchen"


_USABLE = frozenset({ReplyStatus.OK, ReplyStatus.BLANK, ReplyStatus.OUT_OF_RANGE})


@dataclass(frozen=True)
class ParsedReply:
    """What one sampled reply says: the 1-based cluster numbers it names and why it may not count."""

    chosen: frozenset[int]
    status: ReplyStatus
    reasoning: str
    dropped: tuple[int, ...] = ()  # out-of-range numbers seen, sorted; TOO_LARGE stands for any huge one

    @property
    def usable(self) -> bool:
        """A real vote (possibly for nothing): an answer line naming a valid cluster, or a deliberate blank.

        "Answer: 99" alone is not: a model that names clusters that do not exist has not read them.
        """
        if self.status is ReplyStatus.OUT_OF_RANGE:
            return bool(self.chosen)
        return self.status in _USABLE


def parse_reply(text: str | None, n_clusters: int) -> ParsedReply:
    """Read the last answer line of a reply about clusters numbered 1..n_clusters.

    If the answer line is blank and the next non-blank line holds only numbers ("Answer:" then
    "2, 4" below it, as small models write), that line is taken as the answer.
    """
    if isinstance(n_clusters, bool) or not isinstance(n_clusters, int) or n_clusters < 0:
        raise ValueError(f"n_clusters must be a non-negative int, got {n_clusters!r}")
    if text is None:
        return ParsedReply(frozenset(), ReplyStatus.EMPTY, "")
    if not isinstance(text, str):
        raise TypeError(f"reply text must be a str or None, got {type(text).__name__}")
    if not text.strip():
        return ParsedReply(frozenset(), ReplyStatus.EMPTY, "")
    # NFKC folds full-width and compatibility forms ("Ａｎｓｗｅｒ： ３") into what the patterns expect.
    lines = unicodedata.normalize("NFKC", text).splitlines()
    found = _last_answer_marker(lines)
    if found is None:
        return ParsedReply(frozenset(), ReplyStatus.NO_ANSWER, _reasoning("\n".join(lines)))
    line_index, marker = found
    line = lines[line_index]
    reasoning = _reasoning("\n".join([*lines[:line_index], line[:marker.start()]]))
    answer = line[marker.end():]
    if not answer.strip(_EMPHASIS_AND_SPACE):
        answer = _number_line_below(lines, line_index) or answer
    return _read_answer(answer, n_clusters, reasoning)


def _last_answer_marker(lines: Sequence[str]) -> tuple[int, re.Match[str]] | None:
    for index in range(len(lines) - 1, -1, -1):
        matches = list(_ANSWER_MARKER.finditer(lines[index]))
        if matches:
            return index, matches[-1]
    return None


def _number_line_below(lines: Sequence[str], line_index: int) -> str | None:
    for line in lines[line_index + 1:]:
        if not line.strip():
            continue
        if _NUMBER_LIST_LINE.fullmatch(line) and any("0" <= ch <= "9" for ch in line):
            return line
        return None
    return None


def _read_answer(answer: str, n_clusters: int, reasoning: str) -> ParsedReply:
    chosen: set[int] = set()
    dropped: set[int] = set()
    for digits in _INTEGER.findall(answer):
        digits = digits.lstrip("0") or "0"
        number = int(digits) if len(digits) <= len(str(MAX_CLUSTER_NUMBER)) else TOO_LARGE
        number = min(number, TOO_LARGE)
        if 1 <= number <= n_clusters:
            chosen.add(number)
        else:
            dropped.add(number)
    if dropped:
        return ParsedReply(frozenset(chosen), ReplyStatus.OUT_OF_RANGE, reasoning, tuple(sorted(dropped)))
    if chosen:
        return ParsedReply(frozenset(chosen), ReplyStatus.OK, reasoning)
    # Only an answer with no letters or digits, or one that says "none", is blank: "1.5" and
    # "the kitchen" try to name something, just not a cluster number.
    words = " ".join(re.sub(r"[^a-z0-9/]+", " ", answer.lower()).split())
    if not any(ch.isalnum() for ch in answer) or _NAMES_NOTHING.match(words):
        return ParsedReply(frozenset(), ReplyStatus.BLANK, reasoning)
    return ParsedReply(frozenset(), ReplyStatus.NO_NUMBER, reasoning)


def _reasoning(before_answer: str) -> str:
    marker = _REASONING_MARKER.search(before_answer)
    text = before_answer[marker.end():] if marker else before_answer
    text = text.strip(_REASONING_TRIM)
    return text[:MAX_REASONING_CHARS].rstrip()


# ----------------------------------------------------------------------------------------------
# Scores


def unrotated(reply: ParsedReply, shift: int, n_clusters: int) -> ParsedReply:
    """The reply to a list shown rotated by `shift` places, with its numbers put back in the usual order.

    Place k (1-based) of the rotated list holds cluster ((k - 1 + shift) mod n) + 1.
    """
    if shift == 0 or n_clusters == 0:
        return reply
    chosen = frozenset((number - 1 + shift) % n_clusters + 1 for number in reply.chosen if 1 <= number <= n_clusters)
    return replace(reply, chosen=chosen)


def poll_fractions(replies: Sequence[ParsedReply], n_clusters: int) -> list[float]:
    """pos(c) or neg(c) of the paper: the fraction of all samples naming c.

    Unusable replies are counted as samples that name nothing.
    """
    if not replies:
        raise ValueError("no replies to count: whether that means unscored is the caller's decision")
    if n_clusters < 0:
        raise ValueError(f"n_clusters must be non-negative, got {n_clusters}")
    counts = [0] * n_clusters
    for reply in replies:
        for number in reply.chosen:
            if 1 <= number <= n_clusters:
                counts[number - 1] += 1
    return [count / len(replies) for count in counts]


def _token_word(token: str) -> str:
    return token.strip().lstrip("\u0120\u2581").strip().lower()


def yes_probability(top_logprobs: Sequence[Mapping[str, Any]]) -> float | None:
    """P(yes) / (P(yes) + P(no)) from the first generated token's top candidates, None if neither appears.

    Candidates are ``{"token": str, "logprob": float}``; "Yes", " yes" and "ĠYes" all count for yes.
    Malformed candidates and non-finite log-probabilities are ignored.
    """
    yes_logprobs: list[float] = []
    no_logprobs: list[float] = []
    for candidate in top_logprobs or ():
        read = _word_and_logprob(candidate)
        if read is None:
            continue
        word, logprob = read
        if word == "yes":
            yes_logprobs.append(logprob)
        elif word == "no":
            no_logprobs.append(logprob)
    if not yes_logprobs and not no_logprobs:
        return None
    if not no_logprobs:
        return 1.0
    if not yes_logprobs:
        return 0.0
    # Compare in log space: two very unlikely candidates would underflow to 0 / 0 as probabilities.
    margin = _log_sum_exp(yes_logprobs) - _log_sum_exp(no_logprobs)
    if margin >= 0.0:
        return 1.0 / (1.0 + math.exp(-margin))
    odds = math.exp(margin)
    return odds / (1.0 + odds)


def _word_and_logprob(candidate: Any) -> tuple[str, float] | None:
    """The lower-cased word and log-probability of one top-logprobs candidate, None if it is malformed."""
    if not isinstance(candidate, Mapping):
        return None
    token, logprob = candidate.get("token"), candidate.get("logprob")
    if not isinstance(token, str) or isinstance(logprob, bool) or not isinstance(logprob, (int, float)):
        return None
    if not math.isfinite(logprob):
        return None
    # A log-probability a hair above 0 is rounding; clamping keeps exp() in range.
    return _token_word(token), min(float(logprob), 0.0)


def _log_sum_exp(values: Sequence[float]) -> float:
    top = max(values)
    return top + math.log(sum(math.exp(v - top) for v in values))
