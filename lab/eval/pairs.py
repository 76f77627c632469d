"""`lfg eval-pairs`: episode by episode, which shared episodes each method won or lost against a baseline,
and how many end differently among several methods."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from lab.eval.results import EpisodeKey, EvalReportError, episodes_by_method
from lab.eval.tables import markdown_table


def episode_outcomes(rows: Sequence[dict], baseline: str = "fbe") -> dict[str, dict[str, Any]]:
    """Which shared episodes each method turned from the baseline's failure into a success (won) and back
    (lost), and how many ended after the same steps and path length (`identical`): the counts behind a Δ success,
    which say whether a gain is a few episodes changing hands or many.

    `baseline_turn_backs_won` / `_lost`: the baseline's mean turn-backs in those episodes (None without any
    or where the rows do not count them), to see whether the episodes that change hands are its wandering ones.
    `sign_test_p`: the exact two-sided McNemar p of won against lost (None if no episode changed hands): how
    often a fair coin deciding each changed episode would give a split at least this uneven.
    """
    per_method = episodes_by_method(rows)
    reference = per_method.get(baseline)
    if reference is None:
        return {}
    outcomes: dict[str, dict[str, Any]] = {}
    for method, episodes in per_method.items():
        if method == baseline:
            continue
        shared_keys = [key for key in episodes if key in reference]
        if not shared_keys:
            continue
        won = [k for k in shared_keys if episodes[k]["success"] and not reference[k]["success"]]
        lost = [k for k in shared_keys if reference[k]["success"] and not episodes[k]["success"]]
        alike = [k for k in shared_keys if all(episodes[k].get(f) == reference[k].get(f)
                                               for f in ("success", "steps", "path_length_m"))]
        outcomes[method] = {"episodes": len(shared_keys), "won": len(won), "lost": len(lost),
                            "identical": len(alike), "houses_won": len({k[0] for k in won}),
                            "sign_test_p": _sign_test_p(len(won), len(lost)),
                            "baseline_turn_backs_won": _mean_of(reference, won, "turn_backs"),
                            "baseline_turn_backs_lost": _mean_of(reference, lost, "turn_backs")}
    return outcomes


def _sign_test_p(won: int, lost: int) -> float | None:
    return float(stats.binomtest(won, won + lost, 0.5).pvalue) if won + lost else None


def _mean_of(episodes: dict[EpisodeKey, dict], keys: Sequence[EpisodeKey], name: str) -> float | None:
    values = [float(episodes[k][name]) for k in keys if episodes[k].get(name) is not None]
    return float(np.mean(values)) if values else None


def outcome_spread(rows: Sequence[dict], methods: Sequence[str]) -> dict[str, Any]:
    """Over the episodes every listed method ran: how many end the same way for all (all succeed, all fail)
    and how many not. Where uninformed scores (random) already split many episodes, a success gap of a
    few points between methods is a draw over those episodes, not a property of the scores."""
    per_method = episodes_by_method(rows)
    missing = [m for m in methods if m not in per_method]
    if missing:
        raise EvalReportError("missing_method", f"no rows for {', '.join(missing)}")
    shared_keys = [k for k in per_method[methods[0]] if all(k in per_method[m] for m in methods)]
    outcomes = {k: {bool(per_method[m][k]["success"]) for m in methods} for k in shared_keys}
    split = [k for k, seen in outcomes.items() if len(seen) > 1]
    return {"methods": list(methods), "episodes": len(shared_keys), "split": len(split),
            "split_houses": len({k[0] for k in split}),
            "all_succeed": sum(seen == {True} for seen in outcomes.values()),
            "all_fail": sum(seen == {False} for seen in outcomes.values()),
            "success_in_split": {m: sum(bool(per_method[m][k]["success"]) for k in split) for m in methods}}


def outcomes_table(outcomes: dict[str, dict[str, Any]], baseline: str) -> str:
    """`lfg eval-pairs`' markdown table, one line per method."""
    def figure(value: float | None, digits: int) -> str:
        return "" if value is None else f"{value:.{digits}f}"
    return "\n".join(markdown_table(
        ["method", "episodes", f"won vs {baseline}", "lost", "sign test p", "houses won", "identical",
         f"{baseline} turn-backs in won", "in lost"],
        [[m, str(o["episodes"]), str(o["won"]), str(o["lost"]), figure(o["sign_test_p"], 2), str(o["houses_won"]),
          str(o["identical"]), figure(o["baseline_turn_backs_won"], 1), figure(o["baseline_turn_backs_lost"], 1)]
         for m, o in outcomes.items()])) + "\n"
