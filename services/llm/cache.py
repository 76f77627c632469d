"""The answer cache: a house is not asked about twice (docs/method.md, "Language model backends and the answer cache").

Keyed by everything that decides an answer: the goal, the variant, the model, the prompt version,
the sampling settings and the cluster descriptions in the order shown. SQLite in WAL mode, so a
restart, a new episode in the same house or a second service process reuses what was paid for.
Only complete answers are stored: a failed or partial poll is asked again next time.
"""

from __future__ import annotations

import hashlib
import json
import re
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from services.llm.prompts import EXAMPLE_GOAL

SCHEMA = """
CREATE TABLE IF NOT EXISTS answers (
    key TEXT PRIMARY KEY,
    goal TEXT NOT NULL,
    variant TEXT NOT NULL,
    model TEXT NOT NULL,
    clusters TEXT NOT NULL,
    answer TEXT NOT NULL,
    created_s REAL NOT NULL,
    hits INTEGER NOT NULL DEFAULT 0
)
"""


def cache_key(**parts: Any) -> str:
    """A stable digest of the parts (any JSON-able values)."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


class AnswerCache:
    """SQLite-backed map from cache_key to a JSON answer; `path=None` keeps nothing (cache off)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._db: sqlite3.Connection | None = None
        self.hits = 0
        self.misses = 0
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._db = sqlite3.connect(str(path), check_same_thread=False, timeout=10.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(SCHEMA)
            self._db.commit()

    def get(self, key: str) -> dict[str, Any] | None:
        if self._db is None:
            return None
        with self._lock:
            row = self._db.execute("SELECT answer FROM answers WHERE key = ?", (key,)).fetchone()
            if row is None:
                self.misses += 1
                return None
            self._db.execute("UPDATE answers SET hits = hits + 1 WHERE key = ?", (key,))
            self._db.commit()
        self.hits += 1
        return json.loads(row[0])

    def put(self, key: str, answer: dict[str, Any], *, goal: str, variant: str, model: str,
            clusters: list[str]) -> None:
        if self._db is None:
            return
        with self._lock:
            self._db.execute(
                "INSERT OR REPLACE INTO answers (key, goal, variant, model, clusters, answer, created_s) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                (key, goal, variant, model, json.dumps(clusters), json.dumps(answer), time.time()))
            self._db.commit()

    def size(self) -> int:
        if self._db is None:
            return 0
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM answers").fetchone()[0])

    def close(self) -> None:
        if self._db is not None:
            with self._lock:
                self._db.close()
            self._db = None


def cached_rows(path: Path, columns: str) -> list[tuple]:
    """Every answer's `columns`, read-only: a running service may be writing the same file."""
    if not path.is_file():
        raise FileNotFoundError(f"no answer cache at {path}")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return db.execute(f"SELECT {columns} FROM answers ORDER BY variant").fetchall()
    finally:
        db.close()


_CLUSTER_NUMBER = re.compile(r"\bclusters?\s+(\d+)", re.IGNORECASE)


def reasoning_audit(path: Path, example_goal: str = EXAMPLE_GOAL) -> list[dict[str, Any]]:
    """Per variant, how often the kept reasonings name a cluster the prompt did not show, or the example's goal.

    The positions and AUCs say the small model's votes carry no meaning; this says whether its reasoning
    even reads the question: a "cluster 5" in a set of three, or the few-shot example's object in place
    of the goal, is a reply copied from the example rather than worked out (the example's object counts
    only where it is neither the goal nor among the labels shown). Only the reasonings the
    cache keeps (a few per answer, cut short) are read, and only the first number after each "cluster",
    so both shares are lower bounds.
    """
    example = re.compile(rf"\b{re.escape(example_goal)}", re.IGNORECASE)
    counts: dict[str, dict[str, int]] = {}
    for variant, goal, clusters, text in cached_rows(path, "variant, goal, clusters, answer"):
        shown = len(json.loads(clusters))
        example_was_shown = bool(example.search(goal) or example.search(clusters))
        entry = counts.setdefault(variant, {"answers": 0, "reasonings": 0, "unseen_cluster": 0, "example_goal": 0})
        entry["answers"] += 1
        for reasoning in json.loads(text).get("reasonings") or []:
            entry["reasonings"] += 1
            numbers = [int(n) for n in _CLUSTER_NUMBER.findall(reasoning)]
            entry["unseen_cluster"] += any(not 1 <= n <= shown for n in numbers)
            entry["example_goal"] += not example_was_shown and bool(example.search(reasoning))

    def share(entry: dict[str, int], name: str) -> float | None:
        return round(entry[name] / entry["reasonings"], 3) if entry["reasonings"] else None

    return [{"variant": variant, **entry, "unseen_cluster_share": share(entry, "unseen_cluster"),
             "example_goal_share": share(entry, "example_goal")} for variant, entry in sorted(counts.items())]


def position_profile(path: Path, max_clusters: int = 6) -> list[dict[str, Any]]:
    """Mean pos and neg by the place a cluster had in the prompt, per variant and set size.

    A model that reads the labels has no reason to favour a place in the list (clusters are listed
    alphabetically by their labels), so a profile that climbs or falls along the list shows answers
    driven by position, not meaning. Larger sets count as max_clusters, their later places pooled into
    the last one; single-cluster sets and answers without both lists are left out.
    """
    if max_clusters < 1:
        raise ValueError(f"max_clusters must be at least 1, got {max_clusters}")
    sums: dict[tuple[str, int], dict[str, Any]] = {}
    for variant, text in cached_rows(path, "variant, answer"):
        answer = json.loads(text)
        pos, neg = answer.get("pos") or [], answer.get("neg") or []
        if len(pos) < 2 or len(neg) != len(pos):
            continue
        size = min(len(pos), max_clusters)
        entry = sums.setdefault((variant, size), {"sets": 0, "pos": [[] for _ in range(size)],
                                                  "neg": [[] for _ in range(size)]})
        entry["sets"] += 1
        for place, (p, n) in enumerate(zip(pos, neg)):
            place = min(place, size - 1)
            if p is not None:
                entry["pos"][place].append(float(p))
            if n is not None:
                entry["neg"][place].append(float(n))
    return [{"variant": variant, "clusters": size, "sets": entry["sets"],
             "pos_by_place": [round(sum(v) / len(v), 3) if v else None for v in entry["pos"]],
             "neg_by_place": [round(sum(v) / len(v), 3) if v else None for v in entry["neg"]]}
            for (variant, size), entry in sorted(sums.items())]
