"""`lfg eval-compare`: whether two runs of the same episodes came out the same, row by row.

Rows are paired by (method, job): the job names the episode independently of the run (world, house, seed,
episode index). A refactor that leaves the benchmark step for step identical gives equal rows in every field
the code decides; the fields in IGNORED_FIELDS record how a run went instead, and differ between identical runs.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab.eval.results import EvalReportError, field, load_results, without_run_token

# the fields that record how a run went rather than what the code decided, each with the reason it varies
IGNORED_FIELDS: dict[str, str] = {
    "wall_s": "the episode's time on the clock: the machine's speed and load",
    "code_version": "the commit the rows ran on: what a refactor changes by definition",
    "topology": "processes or inproc: how the services were hosted, not what they decided",
    "worker": "the cluster worker that ran the episode (lfg eval --cluster); absent from a local run's rows",
    # a cluster set answered from the run folder's LLM cache costs no request and no token and counts as a hit
    # (shared/messages.py), so these three follow what earlier episodes, and other methods of the same scorer
    # (the cache is keyed by variant: greedy-random reuses random's answers), had cached in that folder
    "llm_requests": "none for a set answered from the run folder's LLM cache",
    "llm_tokens": "none for a set answered from the run folder's LLM cache",
    "llm_cache_hits": "the sets answered from the run folder's LLM cache",
}
# The score audit's model scores (rounded to 4 decimals) may move in the last digit between machines: the
# sentence-embedding model's CPU arithmetic is not bit for bit the same everywhere, and a score on a rounding
# boundary flips. Anything the robot did differently shows in its steps and path, which compare exactly.
SCORE_TOLERANCE = 1e-3
_PAIRED_BY = ("method", "job")
_SHOWN_FIELDS = 3  # differing fields named per episode: the first ones say where it parted
_SHOWN_CHARS = 40  # of a value (a score audit runs to hundreds)
_ABSENT = object()


@dataclass(frozen=True)
class EpisodeDifference:
    job: str
    fields: tuple[str, ...]  # every differing field, in the row's order
    before: dict[str, Any]
    after: dict[str, Any]


@dataclass(frozen=True)
class MethodComparison:
    method: str
    compared: int  # episodes in both files
    before_only: int
    after_only: int
    differences: tuple[EpisodeDifference, ...]

    @property
    def identical(self) -> bool:
        return self.compared > 0 and not self.differences


def results_path(source: Path) -> Path:
    """An eval folder stands for its results.jsonl."""
    source = Path(source)
    return source / "results.jsonl" if source.is_dir() else source


def load_rows(source: Path) -> list[dict]:
    """The rows of an eval folder or results.jsonl file."""
    path = results_path(source)
    if not path.is_file():
        raise EvalReportError("missing", f"{path} does not exist")
    return load_results(path)


def rows_by_job(rows: Sequence[dict]) -> dict[str, dict[str, dict]]:
    """method -> job -> row, methods in the order they first finished an episode; a rerun's later row counts."""
    grouped: dict[str, dict[str, dict]] = {}
    for index, row in enumerate(rows):
        method, job = (str(field(row, name, index)) for name in _PAIRED_BY)
        grouped.setdefault(method, {})[job] = row
    return grouped


def differing_fields(before: dict, after: dict) -> tuple[str, ...]:
    """The fields the code decides whose values differ, a field missing from the new row included (one the
    earlier row lacks is newer than it, and not compared); episode ids are compared without the token the sim
    adds per run."""
    names = [n for n in before if n not in IGNORED_FIELDS and n not in _PAIRED_BY]
    return tuple(n for n in names if not _same(n, _decided(before, n), _decided(after, n)))


def _same(name: str, before: Any, after: Any) -> bool:
    if name == "score_audit" and isinstance(before, list) and isinstance(after, list):
        return len(before) == len(after) and all(_same_audit_entry(b, a) for b, a in zip(before, after))
    return before == after


def _same_audit_entry(before: Any, after: Any) -> bool:
    """[truth, pos, neg] of one cluster: the truth exactly, the scores within SCORE_TOLERANCE."""
    if not (isinstance(before, list) and isinstance(after, list) and len(before) == len(after) and before):
        return before == after
    scores_close = all(isinstance(b, (int, float)) and isinstance(a, (int, float)) and abs(b - a) <= SCORE_TOLERANCE
                       for b, a in zip(before[1:], after[1:]))
    return before[0] == after[0] and scores_close


def _decided(row: dict, name: str) -> Any:
    value = row.get(name, _ABSENT)
    return without_run_token(value) if name == "episode_id" and isinstance(value, str) else value


def compare_runs(before: Sequence[dict], after: Sequence[dict],
                 methods: Sequence[str] | None = None) -> dict[str, MethodComparison]:
    """Each method's paired episodes and those that differ; by default every method with rows in both files,
    in AFTER's order. A method without an episode in both comes back with nothing compared."""
    old, new = rows_by_job(before), rows_by_job(after)
    if methods is None:
        methods = [m for m in new if m in old]
    comparisons = {}
    for method in methods:
        old_jobs, new_jobs = old.get(method, {}), new.get(method, {})
        shared = [job for job in new_jobs if job in old_jobs]
        differences = []
        for job in shared:
            names = differing_fields(old_jobs[job], new_jobs[job])
            if names:
                differences.append(EpisodeDifference(job, names, old_jobs[job], new_jobs[job]))
        comparisons[method] = MethodComparison(method, len(shared), len(old_jobs.keys() - new_jobs.keys()),
                                               len(new_jobs.keys() - old_jobs.keys()), tuple(differences))
    return comparisons


def unpaired_methods(before: Sequence[dict], after: Sequence[dict]) -> dict[str, list[str]]:
    """Methods with rows in one file only, per file ("BEFORE", "AFTER")."""
    old, new = rows_by_job(before), rows_by_job(after)
    return {"BEFORE": [m for m in old if m not in new], "AFTER": [m for m in new if m not in old]}


def comparison_text(comparisons: dict[str, MethodComparison]) -> str:
    """Per method, episodes compared and how many differ, then each differing episode's first fields."""
    lines = []
    for c in comparisons.values():
        if not c.compared:
            lines.append(f"{c.method}: no episode in both files")
            continue
        unpaired = [f"{n} in {side} only" for n, side in ((c.before_only, "BEFORE"), (c.after_only, "AFTER")) if n]
        differ = len(c.differences)
        lines.append(f"{c.method}: {c.compared} episode{'s' * (c.compared != 1)} compared, {differ} "
                     f"differ{'s' * (differ == 1)}" + (f" ({', '.join(unpaired)})" if unpaired else ""))
        lines += [f"  {d.job}: {_fields_text(d)}" for d in c.differences]
    return "\n".join(lines) + "\n"


def _fields_text(difference: EpisodeDifference) -> str:
    shown = [f"{name} {_value_text(difference.before, name)} -> {_value_text(difference.after, name)}"
             for name in difference.fields[:_SHOWN_FIELDS]]
    more = len(difference.fields) - _SHOWN_FIELDS
    return ", ".join(shown) + (f" (+{more} more: {', '.join(difference.fields[_SHOWN_FIELDS:])})" if more > 0 else "")


def _value_text(row: dict, name: str) -> str:
    if name not in row:
        return "(absent)"
    text = json.dumps(row[name])
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS - 3] + "..."
