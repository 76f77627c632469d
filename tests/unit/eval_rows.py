"""Rows and files the eval report tests share: a results.jsonl row with sensible defaults, a mixed run of
several methods, and reading a report's markdown tables and PNG sizes."""

from __future__ import annotations

from pathlib import Path

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_row(method: str, house: str, episode: int, success: bool, *, seed: int = 0, token: str = "",
             **overrides: object) -> dict:
    """One results.jsonl row of episode `episode` in `house`; `token` stands for the sim's run token."""
    row = {"method": method, "house": house, "episode_id": f"{house}-{episode}{token}", "success": success,
           "spl": 0.5 if success else 0.0, "soft_spl": 0.6 if success else 0.2, "dtg_m": 0.3 if success else 4.0,
           "steps": 120, "path_length_m": 9.0, "geodesic_start_m": 6.0, "llm_requests": 0, "llm_tokens": 0,
           "llm_cache_hits": 0, "wall_s": 2.0, "seed": seed, "world": "procedural", "cluster_threshold_m": None}
    row.update(overrides)
    return row


def write_jsonl(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def mixed_rows() -> list[dict]:
    """Ten episodes in three houses of FBE, table 1 and 2 methods, a threshold sweep and a method of neither."""
    rows = []
    for method in ("fbe", "greedy", "lfg", "no-cot", "lfg@3m", "lfg@2m", "my-variant"):
        for i in range(10):
            threshold = {"lfg@3m": 3.0, "lfg@2m": 2.0}.get(method)
            wins = {"fbe": i < 4, "greedy": i < 5, "lfg": i < 9}.get(method, i < 6)
            rows.append(make_row(method, f"h{i % 3}", i, wins, token="~c0ffee", cluster_threshold_m=threshold,
                                 llm_requests=0 if method == "fbe" else 5, llm_tokens=0 if method == "fbe" else 800))
    return rows


def line_of(markdown: str, section: str, method: str) -> str:
    """The line of `method` in the markdown table under `## section`."""
    body = markdown.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    return next(line for line in body.splitlines() if line.startswith(f"| {method} |"))


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG's IHDR chunk."""
    header = path.read_bytes()[:24]
    assert header[:8] == PNG_MAGIC
    return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")
