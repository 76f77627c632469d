"""Per-method figures of `lfg eval`'s rows: what summary.json holds per method, the record's method order,
each world's figures for the record table and plot, and the speed of finished runs."""

from __future__ import annotations

import collections
import re
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from lab.eval.results import by_method, field, numbers
from lab.eval.stats import Interval, mean_interval, paired_differences, score_auc
from lab.methods import ABLATION_METHODS, TABLE1_METHODS

_THRESHOLD_SUFFIX = re.compile(r"@([0-9]+(?:\.[0-9]+)?)m?$")

# a world's per-method summary, paired Δ success and paired Δ SPL against FBE
WorldFigures = tuple[dict[str, dict], dict[str, Interval], dict[str, Interval]]


def summarise(rows: Sequence[dict]) -> dict[str, dict]:
    """Per-method figures, methods in the order they first finished an episode."""
    summary: dict[str, dict] = {}
    for method, group in by_method(rows).items():
        dtg = mean_interval(numbers(group, "dtg_m"), clip_to_unit=False)
        summary[method] = {
            "episodes": len(group),
            "success": mean_interval([bool(field(r, "success", i)) for i, r in enumerate(group)],
                                     binary=True).as_dict(),
            "spl": mean_interval(numbers(group, "spl")).as_dict(),
            "soft_spl": mean_interval(numbers(group, "soft_spl")).as_dict(),
            "dtg_m": Interval(dtg.mean, max(0.0, dtg.low), dtg.high).as_dict(),  # a distance is never negative
            "llm_requests_per_episode": float(np.mean(numbers(group, "llm_requests"))),
            "llm_tokens_per_episode": float(np.mean(numbers(group, "llm_tokens"))),
            "llm_prompt_tokens_per_episode": _prompt_tokens(group),
            "llm_cache_hits_per_episode": float(np.mean(numbers(group, "llm_cache_hits", default=0.0))),
            "wall_s_per_episode": float(np.mean(numbers(group, "wall_s"))),
            **_turn_backs(group),
            **score_auc(group),
            "houses": len({str(field(r, "house", i)) for i, r in enumerate(group)}),
            "cluster_threshold_m": _threshold_of(method, group),
            "code_versions": _code_versions(group),
            "timed_out_episodes": sum(1 for r in group if (r.get("timed_out_steps") or 0) > 0),
            "timed_out_by": _timed_out_by(group),
        }
    return summary


def is_threshold_sweep(method: str) -> bool:
    """A method run at a cluster threshold of its own ("lfg@6m", "oracle@auc0.7@2m"; not "oracle@auc0.7")."""
    return _THRESHOLD_SUFFIX.search(method) is not None


def _threshold_of(method: str, rows: Sequence[dict]) -> float | None:
    """The sweep's cluster threshold: the rows' own value if they agree, else the name's "@3m" suffix."""
    recorded = {row.get("cluster_threshold_m") for row in rows} - {None}
    if len(recorded) == 1:
        return float(recorded.pop())
    match = _THRESHOLD_SUFFIX.search(method)
    return float(match.group(1)) if match else None


def _timed_out_by(rows: Sequence[dict]) -> dict[str, int]:
    """Steps given up per input over the rows that say which (rows before `timed_out_by` do not)."""
    totals: collections.Counter[str] = collections.Counter()
    for row in rows:
        totals.update(row.get("timed_out_by") or {})
    return dict(sorted(totals.items()))


def _code_versions(rows: Sequence[dict]) -> dict[str, int]:
    """Episodes per code version, oldest rows first ("unrecorded" before rows carried it)."""
    return dict(collections.Counter(str(row.get("code_version") or "unrecorded") for row in rows))


def _turn_backs(rows: Sequence[dict]) -> dict[str, float | int | None]:
    """Mean turn-backs over the rows that record them (results written before they were counted do not)."""
    counts = [float(row["turn_backs"]) for row in rows if row.get("turn_backs") is not None]
    return {"turn_backs_per_episode": float(np.mean(counts)) if counts else None, "turn_backs_episodes": len(counts)}


def record_order(methods: Iterable[str]) -> list[str]:
    """The record's method order: the paper's table 1, then its ablations, each with its threshold sweep."""
    order = [*TABLE1_METHODS, *ABLATION_METHODS]
    return sorted(dict.fromkeys(methods),
                  key=lambda m: (order.index(m.split("@")[0]) if m.split("@")[0] in order else len(order), m))


def world_figures(worlds: dict[str, Sequence[dict]]) -> dict[str, WorldFigures]:
    """Each world's summary and paired Δ success and Δ SPL against FBE: what the record table and plot show."""
    return {name: (summarise(rows), paired_differences(rows, metric="success"),
                   paired_differences(rows, metric="spl")) for name, rows in worlds.items()}


def speed_table(rows: Sequence[dict]) -> list[dict[str, Any]]:
    """Episodes per minute and steps per second per (method, topology), from the episodes' own wall_s
    (stack start-up, paid once per method, is left out)."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        groups.setdefault((str(row["method"]), str(row.get("topology", "?"))), []).append(row)
    table = []
    for (method, topology), group in groups.items():
        wall_s = sum(float(r["wall_s"]) for r in group)
        steps = sum(int(r["steps"]) for r in group)
        table.append({"method": method, "topology": topology, "episodes": len(group), "wall_s": round(wall_s, 1),
                      "episodes_per_min": round(60 * len(group) / wall_s, 2) if wall_s else None,
                      "steps_per_s": round(steps / wall_s, 1) if wall_s else None,
                      "minutes_per_100_episodes": round(100 * wall_s / len(group) / 60, 1)})
    return table


def topology_ratios(rows: Sequence[dict]) -> list[dict[str, Any]]:
    """Per method run under both topologies: processes' episodes per minute over inproc's, on the episodes both
    ran (the first episodes of a set are not its average: compare the same ones), and how many of them took the
    same number of steps (a lockstep episode should not depend on the topology)."""
    walls: dict[tuple[str, str], dict[str, dict]] = {}
    for row in rows:
        if "wall_s" in row and "steps" in row and "job" in row:
            walls.setdefault((str(row["method"]), str(row.get("topology"))), {})[row["job"]] = row
    table = []
    for method in dict.fromkeys(m for m, _ in walls):
        inproc, processes = walls.get((method, "inproc"), {}), walls.get((method, "processes"), {})
        shared = [job for job in inproc if job in processes]
        if not shared:
            continue
        inproc_s = sum(float(inproc[j]["wall_s"]) for j in shared)
        processes_s = sum(float(processes[j]["wall_s"]) for j in shared)
        table.append({"method": method, "episodes": len(shared),
                      "inproc_episodes_per_min": round(60 * len(shared) / inproc_s, 2),
                      "processes_episodes_per_min": round(60 * len(shared) / processes_s, 2),
                      "processes_over_inproc": round(inproc_s / processes_s, 3),
                      "same_steps": sum(inproc[j]["steps"] == processes[j]["steps"] for j in shared)})
    return table


def _prompt_tokens(group: list[dict]) -> float | None:
    """Mean prompt tokens an episode, over the rows that count them apart (None before they did)."""
    counted = [r for r in group if "llm_prompt_tokens" in r]
    return float(np.mean(numbers(counted, "llm_prompt_tokens"))) if counted else None
