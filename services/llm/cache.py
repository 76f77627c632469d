"""The answer cache: a house is not asked about twice (DESIGN section 7).

Keyed by everything that decides an answer: the goal, the variant, the model, the prompt version,
the sampling settings and the cluster descriptions in the order shown. SQLite in WAL mode, so a
restart, a new episode in the same house or a second service process reuses what was paid for.
Only complete answers are stored: a failed or partial poll is asked again next time.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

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


def position_profile(path: Path, max_clusters: int = 6) -> list[dict[str, Any]]:
    """Mean pos and neg by the place a cluster had in the prompt, per variant and set size.

    A model that reads the labels has no reason to favour a place in the list (clusters are listed
    alphabetically by their labels), so a profile that climbs or falls along the list shows answers
    driven by position, not meaning. Larger sets count as max_clusters, their later places pooled into
    the last one; single-cluster sets and answers without both lists are left out.
    """
    if max_clusters < 1:
        raise ValueError(f"max_clusters must be at least 1, got {max_clusters}")
    if not path.is_file():
        raise FileNotFoundError(f"no answer cache at {path}")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = db.execute("SELECT variant, answer FROM answers ORDER BY variant").fetchall()
    finally:
        db.close()
    sums: dict[tuple[str, int], dict[str, Any]] = {}
    for variant, text in rows:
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
