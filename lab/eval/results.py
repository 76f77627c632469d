"""The rows of `lfg eval`'s results.jsonl: loading, grouping by method and episode, merging several files.

`lfg eval` appends one JSON row per finished episode; every report reads only those rows, so a report can be
rebuilt from a partial or crashed run.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

_RUN_TOKEN = re.compile(r"~[0-9a-fA-F]+$")


class EvalReportError(ValueError):
    """Results that cannot be reported on; ``reason`` is a short label for what is wrong."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


EpisodeKey = tuple[str, str, int]


REFUSED = "refused"  # the end_reason of an episode the sim would not run: no measurement


def load_results(path: Path) -> list[dict]:
    """The measured rows of results.jsonl, each (method, job) once (its last row); a torn last line is what a
    crash mid-append leaves, so it only warns. Episodes the sim refused are not measurements: refused_rows."""
    last: dict[Any, dict] = {}
    for row in read_rows(path):
        if row.get("end_reason") != REFUSED:
            key = (row.get("method"), row.get("job")) if "job" in row else id(row)
            last.pop(key, None)  # re-inserted: a rerun's row takes the later place
            last[key] = row
    return list(last.values())


def refused_rows(path: Path) -> list[dict]:
    """The rows of episodes the sim refused, each (method, job) once."""
    return list({(row.get("method"), row.get("job")): row for row in read_rows(path)
                 if row.get("end_reason") == REFUSED}.values())


def read_rows(path: Path) -> list[dict]:
    """Every row of results.jsonl as written."""
    path = Path(path)
    numbered = [(number, line) for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
                if line.strip()]
    rows: list[dict] = []
    for index, (number, line) in enumerate(numbered):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            row = None
        if isinstance(row, dict):
            rows.append(row)
            continue
        if index == len(numbered) - 1:
            log.warning("ignoring a malformed last line (interrupted write?)",
                        extra={"path": str(path), "line": number})
            continue
        raise EvalReportError("malformed_line", f"{path}: line {number} is not a JSON object")
    return rows


def field(row: dict, name: str, index: int) -> Any:
    """``row[name]``, or an error naming the row (``index``) and the field it lacks."""
    try:
        return row[name]
    except KeyError:
        raise EvalReportError("missing_field", f"row {index} has no {name!r}") from None


def by_method(rows: Sequence[dict]) -> dict[str, list[dict]]:
    """Rows per method, methods in the order they first finished an episode."""
    grouped: dict[str, list[dict]] = {}
    for index, row in enumerate(rows):
        grouped.setdefault(str(field(row, "method", index)), []).append(row)
    return grouped


def numbers(rows: Sequence[dict], name: str, default: float | None = None) -> list[float]:
    """A numeric column; ``default`` fills rows that lack it (older rows), otherwise a gap is an error."""
    values = []
    for index, row in enumerate(rows):
        value = row.get(name) if default is not None else field(row, name, index)
        if value is None:
            if default is None:
                raise EvalReportError("missing_field", f"row {index} has no value for {name!r}")
            value = default
        values.append(float(value))
    return values


def without_run_token(episode_id: str) -> str:
    """An episode id without the token the sim appends per run ("gen-0-s0-e0~773792" -> "gen-0-s0-e0")."""
    return _RUN_TOKEN.sub("", episode_id)


def episode_key(row: dict, index: int) -> EpisodeKey:
    """What makes two methods' episodes the same episode; the run token only tells runs apart."""
    episode_id = without_run_token(str(field(row, "episode_id", index)))
    return str(field(row, "house", index)), episode_id, int(field(row, "seed", index))


def episodes_by_method(rows: Sequence[dict], needed: Sequence[str] = ("success",)
                       ) -> dict[str, dict[EpisodeKey, dict]]:
    """Each method's rows keyed by episode; if one method ran an episode twice, its later row counts.
    A row without a `needed` field is named here rather than met as a KeyError later."""
    per_method: dict[str, dict[EpisodeKey, dict]] = {}
    for index, row in enumerate(rows):
        for name in needed:
            field(row, name, index)
        per_method.setdefault(str(field(row, "method", index)), {})[episode_key(row, index)] = row
    return per_method


def merge_results(sources: Sequence[tuple[Path, dict[str, str]]]) -> list[dict]:
    """The rows of several results files as one run, each file's methods renamed as its mapping says
    (runs made with different settings keep apart). A method's episode found in more than one file
    counts once: the last file's row, as a rerun would."""
    merged: dict[tuple[str, EpisodeKey], dict] = {}
    for path, renames in sources:
        path = Path(path)
        if not path.is_file():
            raise EvalReportError("missing", f"{path} does not exist")
        for index, row in enumerate(load_results(path)):
            method = str(field(row, "method", index))
            row = {**row, "method": renames.get(method, method)}
            key = (row["method"], episode_key(row, index))
            merged.pop(key, None)  # re-inserted: a later file's row also takes the later place
            merged[key] = row
    return list(merged.values())
