"""Prompts of the paper's section 4, "Scoring Subgoals", in the project's own wording.

The language model sees the object clusters numbered 1..N, each described by its label set, and
is asked a positive question (which clusters to search next for the goal) or a negative one (which
clusters would waste the robot's time), with chain-of-thought and one in-context example; every
reply ends in ``Answer: i, j``. A second, per-cluster yes/no question is scored from the first
token's log-probabilities instead of sampled text.

Labels come from a detector and are treated as untrusted text: they are reduced to a short run of
lower-case letters, digits, spaces and apostrophes before they reach a prompt, so a label cannot
add lines, markdown or an ``Answer:`` of its own.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from shared.messages import ClusterInfo

# Part of the LLM cache key: bump whenever any prompt text below changes.
PROMPT_VERSION = "lfg-prompts/1"
MAX_LABEL_CHARS = 32
DEFAULT_MAX_CLUSTERS = 16
DEFAULT_MAX_LABELS = 10
# Longer input is not a label; bounding it keeps NFKC (which may expand text) cheap on junk.
MAX_RAW_LABEL_CHARS = 1024

Polarity = Literal["positive", "negative"]
POLARITIES: tuple[Polarity, ...] = ("positive", "negative")

_ALLOWED_CHARS = frozenset("abcdefghijklmnopqrstuvwxyz0123456789 '")


class PromptError(ValueError):
    """A prompt that cannot be built; ``reason`` is a short label for counters."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


# ----------------------------------------------------------------------------------------------
# Labels and cluster descriptions


def normalise_label(raw: str, max_chars: int = MAX_LABEL_CHARS) -> str | None:
    """Untrusted detector text -> a short plain label, or None if nothing usable is left."""
    if max_chars < 1:
        raise ValueError(f"max_chars must be at least 1, got {max_chars}")
    if not isinstance(raw, str):
        return None
    text = unicodedata.normalize("NFKC", raw[:MAX_RAW_LABEL_CHARS]).lower()
    # Separators and line breaks become spaces so "tv_stand" or "sink\ntowel" keep their word gap.
    text = "".join(" " if ch in "_-" or ch.isspace() else ch for ch in text)
    text = "".join(ch for ch in text if ch in _ALLOWED_CHARS)
    text = " ".join(text.split())
    if len(text) > max_chars:
        text = _cut_at_word(text, max_chars)
    if not any(ch.isalnum() for ch in text):
        return None
    return text


def _cut_at_word(text: str, max_chars: int) -> str:
    head = text[:max_chars]
    if text[max_chars] == " ":
        return head.rstrip()
    last_space = head.rfind(" ")
    if last_space > 0:
        return head[:last_space].rstrip()
    return head


@dataclass(frozen=True)
class ClusterDescription:
    """One cluster as the language model sees it; ``key`` ties the answer back to the cluster."""

    key: str
    labels: tuple[str, ...]  # normalised, de-duplicated, sorted

    def __post_init__(self) -> None:
        # The labels go verbatim into a prompt: hold the invariant here, not in every caller.
        if not self.labels:
            raise PromptError("no_labels", f"cluster {self.key[:60]!r} has no labels")
        for label in self.labels:
            if not isinstance(label, str) or normalise_label(label) != label:
                raise PromptError("bad_label", f"{str(label)[:60]!r} is not a normalised label")
        if tuple(sorted(set(self.labels))) != tuple(self.labels):
            raise PromptError("bad_label", "labels must be sorted and unique")

    @property
    def text(self) -> str:
        return ", ".join(self.labels)


def describe_clusters(clusters: Sequence[ClusterInfo], max_clusters: int = DEFAULT_MAX_CLUSTERS,
                      max_labels: int = DEFAULT_MAX_LABELS) -> list[ClusterDescription]:
    """What the LLM is shown: bounded, normalised, in a stable order so the same set gives the same prompt.

    Clusters left without a usable label are dropped. Clusters sharing a key (the same label set
    seen in two places) are shown once, since they share their scores anyway; their instance
    counts add up when choosing which ``max_clusters`` to keep (the most instances first).
    """
    if max_clusters < 1 or max_labels < 1:
        raise ValueError(f"max_clusters and max_labels must be at least 1, got {max_clusters}, {max_labels}")
    by_key: dict[str, tuple[ClusterDescription, int]] = {}
    for cluster in clusters:
        labels = sorted({label for label in map(normalise_label, cluster.labels) if label is not None})
        if not labels:
            continue
        description = ClusterDescription(cluster.key, tuple(labels[:max_labels]))
        if cluster.key in by_key:
            kept, count = by_key[cluster.key]
            by_key[cluster.key] = (kept, count + cluster.instance_count)
        else:
            by_key[cluster.key] = (description, cluster.instance_count)
    ranked = sorted(by_key.values(), key=lambda item: (-item[1], item[0].text, item[0].key))
    kept = [description for description, _ in ranked[:max_clusters]]
    return sorted(kept, key=lambda d: (d.text, d.key))


# ----------------------------------------------------------------------------------------------
# Polling prompts (positive and negative)

_ROLE = (
    "You are helping a household robot find an object. The robot has mapped part of a home and has "
    "grouped the objects it recognised into clusters of objects that stand close together. Each "
    "cluster is shown on its own numbered line, listing the kinds of objects in it."
)

_JOB: dict[Polarity, str] = {
    "positive": (
        "Your job: pick the clusters the robot should explore next, because the object it is looking "
        "for is most likely to be found near them."
    ),
    "negative": (
        "Your job: pick the clusters the robot should stay away from, because the object it is looking "
        "for is unlikely to be near them and searching there would waste time."
    ),
}

_FORMAT_WITH_REASONING = (
    "Reply in exactly this format:\n"
    "Reasoning: <a few sentences on what part of a home each cluster suggests and whether the object "
    "belongs there>\n"
    "Answer: <the numbers of the chosen clusters separated by commas, or nothing after the colon if no "
    "cluster fits>"
)

_FORMAT_ANSWER_ONLY = (
    "Reply with one line in exactly this format:\n"
    "Answer: <the numbers of the chosen clusters separated by commas, or nothing after the colon if no "
    "cluster fits>"
)

_NOTES = (
    "Notes: each kind of object is listed once per cluster, however many of it the robot saw. Rooms "
    "are not named; work out what each area is from the objects in it."
)

_QUESTION: dict[Polarity, str] = {
    "positive": "Which clusters should the robot search next to find the {goal}?",
    "negative": "Which clusters should the robot avoid, because looking for the {goal} there would waste time?",
}

EXAMPLE_GOAL = "pillow"  # the few-shot example's object; `lfg llm-audit` looks for it in replies
_EXAMPLE_CLUSTERS: tuple[tuple[str, ...], ...] = (
    ("dishwasher", "oven", "stove"),
    ("bed", "dresser", "nightstand"),
    ("bathtub", "mirror", "towel"),
    ("bookshelf", "couch", "rug"),
)
_EXAMPLE_REASONING: dict[Polarity, str] = {
    "positive": (
        "Cluster 1 holds cooking appliances, a kitchen, and cluster 3 looks like a bathroom; pillows are "
        "rarely kept in either. Cluster 2 has a bed and a nightstand, so it is a bedroom, where a pillow "
        "is nearly always found. Cluster 4 has a couch in a living area, and couches often carry pillows."
    ),
    "negative": (
        "A pillow usually lies on a bed or a couch. Cluster 2 is a bedroom and cluster 4 a living area "
        "with a couch, so both deserve a look. Cluster 1 is a kitchen and cluster 3 a bathroom; a pillow "
        "is seldom left in either, so searching them would most likely be wasted effort."
    ),
}
_EXAMPLE_ANSWER: dict[Polarity, str] = {"positive": "2, 4", "negative": "1, 3"}


def _numbered(texts: Sequence[str]) -> str:
    return "\n".join(f"{number}. {text}" for number, text in enumerate(texts, start=1))


def _user_turn(goal: str, cluster_texts: Sequence[str], polarity: Polarity) -> str:
    return (f"Object to find: {goal}\n"
            f"Clusters seen so far:\n{_numbered(cluster_texts)}\n"
            f"{_QUESTION[polarity].format(goal=goal)}")


def _normalised_goal(goal: str) -> str:
    normalised = normalise_label(goal)
    if normalised is None:
        raise PromptError("empty_goal", f"goal {str(goal)[:60]!r} has no usable text")
    return normalised


def _check_polarity(polarity: str) -> None:
    if polarity not in POLARITIES:
        raise PromptError("bad_polarity", f"polarity must be one of {POLARITIES}, got {polarity!r}")


def polling_messages(goal: str, clusters: Sequence[ClusterDescription], polarity: Polarity,
                     chain_of_thought: bool = True) -> list[dict[str, str]]:
    """OpenAI chat messages (role/content dicts): system, example user, example assistant, real user."""
    _check_polarity(polarity)
    goal_text = _normalised_goal(goal)
    if not clusters:
        raise PromptError("no_clusters", "there is no cluster to ask about")
    answer_format = _FORMAT_WITH_REASONING if chain_of_thought else _FORMAT_ANSWER_ONLY
    system = "\n\n".join((_ROLE, _JOB[polarity], answer_format, _NOTES))
    example_answer = f"Answer: {_EXAMPLE_ANSWER[polarity]}"
    if chain_of_thought:
        example_answer = f"Reasoning: {_EXAMPLE_REASONING[polarity]}\n{example_answer}"
    example_texts = [", ".join(labels) for labels in _EXAMPLE_CLUSTERS]
    return [
        {"role": "system", "content": system},
        {"role": "user", "content": _user_turn(EXAMPLE_GOAL, example_texts, polarity)},
        {"role": "assistant", "content": example_answer},
        {"role": "user", "content": _user_turn(goal_text, [c.text for c in clusters], polarity)},
    ]


# ----------------------------------------------------------------------------------------------
# Yes/no prompt (log-probability scoring)

_YES_NO_SYSTEM = (
    "You know where things are usually kept in a home. Reply with a single word: Yes or No."
)


def yes_no_messages(goal: str, cluster: ClusterDescription) -> list[dict[str, str]]:
    """One short question per cluster whose first reply token should be Yes or No (log-probability scoring)."""
    goal_text = _normalised_goal(goal)
    question = (f"A robot is searching a home for this object: {goal_text}. In one part of the home it "
                f"has spotted: {cluster.text}. Would the {goal_text} probably be found close to these "
                f"objects? Reply Yes or No.")
    return [{"role": "system", "content": _YES_NO_SYSTEM}, {"role": "user", "content": question}]
