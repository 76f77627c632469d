"""The report of `lfg eval`: per-method figures with 95% intervals, paired gains over FBE, tables and a plot.

`lfg eval` appends one JSON row per finished episode to ``results.jsonl``; everything here reads only
those rows, so a report can be rebuilt from a partial or crashed run.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.lines
import matplotlib.pyplot as plt
import numpy as np
from scipy import stats

from lab.methods import ABLATION_METHODS, PAPER_HM3D, TABLE1_METHODS
from shared.config import PlannerSettings

log = logging.getLogger(__name__)

_Z95 = float(stats.norm.ppf(0.975))
_RUN_TOKEN = re.compile(r"~[0-9a-fA-F]+$")
_THRESHOLD_SUFFIX = re.compile(r"@([0-9]+(?:\.[0-9]+)?)m?$")
_MISSING = "—"
_W_POS = float(PlannerSettings.model_fields["w_pos"].default)
_W_NEG = float(PlannerSettings.model_fields["w_neg"].default)


class EvalReportError(ValueError):
    """Results that cannot be reported on; ``reason`` is a short label for what is wrong."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float  # 95% confidence interval

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


# ------------------------------------------------------------------------------------------- statistics


def _wilson(successes: float, n: int) -> tuple[float, float]:
    """Wilson score bounds: unlike the normal approximation they stay inside [0, 1] and are sane near 0 or 1."""
    p = successes / n
    z2 = _Z95 * _Z95
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = _Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # at p = 0 or 1 the bound is exactly p on paper; min/max stop rounding from leaving it a hair off
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))


def mean_interval(values: Sequence[float], *, binary: bool = False,
                  clip_to_unit: bool | None = None) -> Interval:
    """Mean with a 95% interval: Wilson for success rates, Student t otherwise.

    ``clip_to_unit`` None clips the t interval to [0, 1] when every value lies there (rates such as SPL);
    False never clips, which differences and distances need.
    """
    data = np.asarray([float(v) for v in values], dtype=float)
    n = len(data)
    if n == 0:
        raise EvalReportError("empty", "no values to average")
    if not np.all(np.isfinite(data)):
        raise EvalReportError("not_finite", "values contain NaN or infinity")
    mean = float(data.mean())
    if binary and not np.all((data == 0.0) | (data == 1.0)):
        raise EvalReportError("not_binary", "binary=True needs values that are 0/1 or booleans")
    if binary:  # Wilson is defined from one episode on: 1 failure in 1 is [0, 79%], not [0, 0]
        low, high = _wilson(float(data.sum()), n)
        return Interval(mean, low, high)
    if n == 1:  # no spread to estimate from one value (the success rate's interval shows how little 1 says)
        return Interval(mean, mean, mean)
    half = float(stats.t.ppf(0.975, n - 1)) * float(data.std(ddof=1)) / math.sqrt(n)
    low, high = mean - half, mean + half
    unit = bool(np.all((data >= 0.0) & (data <= 1.0))) if clip_to_unit is None else clip_to_unit
    if unit:
        low, high = max(0.0, low), min(1.0, high)
    return Interval(mean, low, high)


# ------------------------------------------------------------------------------------------------ rows


def load_results(path: Path) -> list[dict]:
    """Rows of results.jsonl; a torn last line is what a crash mid-append leaves, so it only warns."""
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


def _field(row: dict, name: str, index: int) -> Any:
    try:
        return row[name]
    except KeyError:
        raise EvalReportError("missing_field", f"row {index} has no {name!r}") from None


def _by_method(rows: Sequence[dict]) -> dict[str, list[dict]]:
    grouped: dict[str, list[dict]] = {}
    for index, row in enumerate(rows):
        grouped.setdefault(str(_field(row, "method", index)), []).append(row)
    return grouped


def _numbers(rows: Sequence[dict], name: str, default: float | None = None) -> list[float]:
    """A numeric column; ``default`` fills rows that lack it (older rows), otherwise a gap is an error."""
    values = []
    for index, row in enumerate(rows):
        value = row.get(name) if default is not None else _field(row, name, index)
        if value is None:
            if default is None:
                raise EvalReportError("missing_field", f"row {index} has no value for {name!r}")
            value = default
        values.append(float(value))
    return values


def _threshold_of(method: str, rows: Sequence[dict]) -> float | None:
    """The sweep's cluster threshold: the rows' own value if they agree, else the name's "@3m" suffix."""
    recorded = {row.get("cluster_threshold_m") for row in rows} - {None}
    if len(recorded) == 1:
        return float(recorded.pop())
    match = _THRESHOLD_SUFFIX.search(method)
    return float(match.group(1)) if match else None


def summarise(rows: Sequence[dict]) -> dict[str, dict]:
    """Per-method figures, methods in the order they first finished an episode."""
    summary: dict[str, dict] = {}
    for method, group in _by_method(rows).items():
        dtg = mean_interval(_numbers(group, "dtg_m"), clip_to_unit=False)
        summary[method] = {
            "episodes": len(group),
            "success": mean_interval([bool(_field(r, "success", i)) for i, r in enumerate(group)],
                                     binary=True).as_dict(),
            "spl": mean_interval(_numbers(group, "spl")).as_dict(),
            "soft_spl": mean_interval(_numbers(group, "soft_spl")).as_dict(),
            "dtg_m": Interval(dtg.mean, max(0.0, dtg.low), dtg.high).as_dict(),  # a distance is never negative
            "llm_requests_per_episode": float(np.mean(_numbers(group, "llm_requests"))),
            "llm_tokens_per_episode": float(np.mean(_numbers(group, "llm_tokens"))),
            "llm_cache_hits_per_episode": float(np.mean(_numbers(group, "llm_cache_hits", default=0.0))),
            "wall_s_per_episode": float(np.mean(_numbers(group, "wall_s"))),
            **_turn_backs(group),
            **score_auc(group),
            "houses": len({str(_field(r, "house", i)) for i, r in enumerate(group)}),
            "cluster_threshold_m": _threshold_of(method, group),
            "code_versions": _code_versions(group),
            "timed_out_episodes": sum(1 for r in group if (r.get("timed_out_steps") or 0) > 0),
            "timed_out_by": _timed_out_by(group),
        }
    return summary


def _timed_out_by(rows: Sequence[dict]) -> dict[str, int]:
    """Steps given up per input over the rows that say which (rows before `timed_out_by` do not)."""
    totals: collections.Counter[str] = collections.Counter()
    for row in rows:
        totals.update(row.get("timed_out_by") or {})
    return dict(sorted(totals.items()))


def _timed_out_text(summary: dict[str, dict]) -> str:
    """A warning for episodes with steps decided on a timeout: in lockstep they depended on machine speed."""
    counts = {m: s.get("timed_out_episodes", 0) for m, s in summary.items()}
    if not any(counts.values()):
        return ""

    def kinds(m: str) -> str:
        by = summary[m].get("timed_out_by") or {}
        return f" (steps given up on {', '.join(f'{kind} {steps}' for kind, steps in by.items())})" if by else ""

    return ("Episodes with a step decided on a timeout (an input given up on; in lockstep their results depend on "
            "the machine's speed): " + ", ".join(f"{m} {n} of {summary[m]['episodes']}{kinds(m)}"
                                                 for m, n in counts.items() if n) + ".")


def _code_versions(rows: Sequence[dict]) -> dict[str, int]:
    """Episodes per code version, oldest rows first ("unrecorded" before rows carried it)."""
    return dict(collections.Counter(str(row.get("code_version") or "unrecorded") for row in rows))


def _turn_backs(rows: Sequence[dict]) -> dict[str, float | int | None]:
    """Mean turn-backs over the rows that record them (results written before they were counted do not)."""
    counts = [float(row["turn_backs"]) for row in rows if row.get("turn_backs") is not None]
    return {"turn_backs_per_episode": float(np.mean(counts)) if counts else None, "turn_backs_episodes": len(counts)}


def ranking_auc(truth: Sequence[float], score: Sequence[float]) -> float | None:
    """The chance that a relevant cluster outscores an irrelevant one (ties count half): 0.5 is a scorer
    that knows nothing, 1 the oracle. None when either kind of cluster is missing."""
    relevant = np.asarray(truth, dtype=np.float64) > 0.5
    n_relevant = int(relevant.sum())
    n_other = relevant.size - n_relevant
    if n_relevant == 0 or n_other == 0:
        return None
    ranks = stats.rankdata(np.asarray(score, dtype=np.float64))
    return float((ranks[relevant].sum() - n_relevant * (n_relevant + 1) / 2) / (n_relevant * n_other))


def score_auc(rows: Sequence[dict], resamples: int = 1000, seed: int = 0) -> dict[str, Any]:
    """How well the planner's ranking of the scored clusters (w_pos pos - w_neg neg) agrees with the ground
    truth: pooled over the episodes (`score_auc`), and over pairs of clusters of the same episode only
    (`score_auc_within`), since the planner never compares clusters of different episodes, whose base rates
    and score levels differ. Percentile bootstrap over houses: clusters of one episode are not
    independent, nor are episodes of one house (the same cluster gets the same scores in each). None where no
    row carries a score audit (no scorer, or results older than the audit)."""
    by_house: dict[str, list[np.ndarray]] = {}
    for index, row in enumerate(rows):
        if row.get("score_audit"):
            audit = np.asarray(row["score_audit"], dtype=np.float64).reshape(-1, 3)
            by_house.setdefault(str(_field(row, "house", index)), []).append(audit)
    houses = [np.concatenate(audits) for audits in by_house.values()]
    clusters = sum(len(h) for h in houses)
    auc = _pooled_auc(houses)
    if auc is None:
        return {"score_auc": None, "score_auc_within": None, "audited_clusters": clusters}
    # per house: the within-episode pairs ranked rightly (ties half), and all of them, over its episodes
    within = np.array([np.sum([_within_pairs(a) for a in audits], axis=0) for audits in by_house.values()])
    rng = np.random.default_rng(seed)
    picks = [rng.integers(0, len(houses), len(houses)) for _ in range(resamples)]
    return {"score_auc": _bootstrapped(auc, [_pooled_auc([houses[i] for i in pick]) for pick in picks]),
            "score_auc_within": _bootstrapped(_ratio(within.sum(axis=0)),
                                              [_ratio(within[pick].sum(axis=0)) for pick in picks]),
            "audited_clusters": clusters}


def _bootstrapped(mean: float | None, draws: Sequence[float | None]) -> dict[str, float] | None:
    if mean is None:
        return None
    kept = [d for d in draws if d is not None]
    low, high = np.percentile(kept, [2.5, 97.5]) if kept else (mean, mean)
    return Interval(mean, float(low), float(high)).as_dict()


def _pooled_auc(audits: Sequence[np.ndarray]) -> float | None:
    return _audit_auc(np.concatenate(audits)) if audits else None


def _audit_auc(audit: np.ndarray) -> float | None:
    return ranking_auc(audit[:, 0], _W_POS * audit[:, 1] - _W_NEG * audit[:, 2])


def _within_pairs(audit: np.ndarray) -> tuple[float, float]:
    """One episode's (relevant, irrelevant) pairs the ranking orders rightly (ties half), and all its pairs."""
    auc = _audit_auc(audit)
    if auc is None:
        return 0.0, 0.0
    relevant = int((audit[:, 0] > 0.5).sum())
    pairs = float(relevant * (len(audit) - relevant))
    return auc * pairs, pairs


def _ratio(won_and_pairs: np.ndarray) -> float | None:
    won, pairs = won_and_pairs
    return float(won / pairs) if pairs else None


def _episode_key(row: dict, index: int) -> tuple[str, str, int]:
    """What makes two methods' episodes the same episode; the run token only tells runs apart."""
    episode_id = _RUN_TOKEN.sub("", str(_field(row, "episode_id", index)))
    return str(_field(row, "house", index)), episode_id, int(_field(row, "seed", index))


def _episodes_by_method(rows: Sequence[dict], needed: Sequence[str] = ("success",)
                        ) -> dict[str, dict[tuple[str, str, int], dict]]:
    """Each method's rows keyed by episode; if one method ran an episode twice, its later row counts.
    A row without a `needed` field is named here rather than met as a KeyError later."""
    per_method: dict[str, dict[tuple[str, str, int], dict]] = {}
    for index, row in enumerate(rows):
        for name in needed:
            _field(row, name, index)
        per_method.setdefault(str(_field(row, "method", index)), {})[_episode_key(row, index)] = row
    return per_method


def paired_differences(rows: Sequence[dict], baseline: str = "fbe", metric: str = "success",
                       resamples: int = 2000, seed: int = 0) -> dict[str, Interval]:
    """Mean per-episode gain over the baseline on shared episodes, which cancels out house difficulty:
    for success with Newcombe's paired-proportion interval, otherwise with a t interval on the differences.

    Both treat episodes as independent, which episodes of one house are not (the same rooms, often the
    same clusters and scores). Where a house holds several shared episodes (Gibson: 4 each), the interval
    is widened to cover a percentile bootstrap over houses as well; the episode-level interval is kept
    inside it because a bootstrap of few, discrete differences can shrink to a point.
    If one method ran the same episode twice, its later row counts.
    """
    per_method = {method: {key: float(row[metric]) for key, row in episodes.items()}
                  for method, episodes in _episodes_by_method(rows, needed=(metric,)).items()}
    reference = per_method.get(baseline)
    if reference is None:
        return {}
    differences: dict[str, Interval] = {}
    for method, scores in per_method.items():
        if method == baseline:
            continue
        shared_keys = [key for key in scores if key in reference]
        if len(shared_keys) < 2:
            continue
        ours, theirs = [scores[k] for k in shared_keys], [reference[k] for k in shared_keys]
        if metric == "success":
            interval = paired_proportion_difference(ours, theirs)
        else:
            interval = mean_interval([a - b for a, b in zip(ours, theirs)], clip_to_unit=False)
        by_house: dict[str, list[float]] = {}
        for key, a, b in zip(shared_keys, ours, theirs):
            by_house.setdefault(key[0], []).append(a - b)
        if len(by_house) < len(shared_keys):
            low, high = house_bootstrap(list(by_house.values()), resamples=resamples, seed=seed)
            interval = Interval(interval.mean, min(interval.low, low), max(interval.high, high))
        differences[method] = interval
    return differences


def house_bootstrap(groups: Sequence[Sequence[float]], resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95% percentile bootstrap of the mean over all values, drawing whole groups (houses) with replacement."""
    if not groups or not all(groups):
        raise EvalReportError("empty", "a house bootstrap needs houses with at least one value each")
    sums = np.array([sum(g) for g in groups], dtype=np.float64)
    counts = np.array([len(g) for g in groups], dtype=np.float64)
    draws = np.random.default_rng(seed).integers(0, len(groups), size=(resamples, len(groups)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def paired_proportion_difference(ours: Sequence[float], theirs: Sequence[float]) -> Interval:
    """Difference of two success rates measured on the same episodes, with Newcombe's (1998) interval for
    paired proportions: built from each rate's Wilson bounds and their correlation, it stays inside [-1, 1]
    and, unlike a t interval on the 0/±1 differences, does not collapse to a point when every pair agrees."""
    if len(ours) != len(theirs) or not ours:
        raise EvalReportError("unpaired", "paired success rates need the same, non-zero number of episodes")
    both = sum(1 for a, b in zip(ours, theirs) if a and b)
    only_ours = sum(1 for a, b in zip(ours, theirs) if a and not b)
    only_theirs = sum(1 for a, b in zip(ours, theirs) if b and not a)
    neither = len(ours) - both - only_ours - only_theirs
    n = len(ours)
    p1, p2 = (both + only_ours) / n, (both + only_theirs) / n
    l1, u1 = _wilson(both + only_ours, n)
    l2, u2 = _wilson(both + only_theirs, n)
    margins = (both + only_ours) * (only_theirs + neither) * (both + only_theirs) * (only_ours + neither)
    cross = both * neither - only_ours * only_theirs
    # Newcombe's continuity correction of the correlation: positive products are shrunk by n/2 (not below 0)
    cross = cross - n / 2 if cross > n / 2 else min(cross, 0.0)
    phi = cross / math.sqrt(margins) if margins else 0.0
    delta = p1 - p2
    low = delta - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    high = delta + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return Interval(delta, max(-1.0, low), min(1.0, high))


# ---------------------------------------------------------------------------------------------- tables


def _percent(figure: dict[str, float]) -> str:
    return f"{100 * figure['mean']:.1f} [{100 * figure['low']:.1f}, {100 * figure['high']:.1f}]"


def _metres(figure: dict[str, float]) -> str:
    return f"{figure['mean']:.2f} [{figure['low']:.2f}, {figure['high']:.2f}]"


def _delta(method: str, paired: dict[str, Interval]) -> str:
    interval = paired.get(method)
    if interval is None:
        return _MISSING
    marker = "*" if interval.excludes_zero() else ""
    return f"{100 * interval.mean:+.1f} [{100 * interval.low:.1f}, {100 * interval.high:.1f}]{marker}"


def _paper(method: str, *keys: str) -> str:
    figures = PAPER_HM3D.get(method, {})
    if not any(key in figures for key in keys):
        return _MISSING
    return " / ".join(f"{figures[key]:.1f}" if key in figures else _MISSING for key in keys)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _is_sweep(method: str) -> bool:
    return "@" in method


def markdown_summary(summary: dict[str, dict], *, title: str, paired: dict[str, Interval] | None = None,
                     world: str = "", paired_spl: dict[str, Interval] | None = None) -> str:
    """The paper's tables 1 and 2 (plus a threshold sweep) for our runs, with the paper's HM3D figures beside."""
    lines = [f"# {title}", ""]
    if world:
        lines += [f"World: {world}", ""]
    if not summary:
        return "\n".join(lines + ["No episodes.", ""])
    lines += [("Figures are means with 95% intervals: Wilson for success, Student t for the others. "
               "The paper's figures are HM3D ObjectNav (another simulator and scene set), for reference only."), ""]
    delta_header = (["Δ success vs FBE"] if paired is not None else []) + \
        (["Δ SPL vs FBE"] if paired_spl is not None else [])

    def delta(method: str) -> list[str]:
        return [_delta(method, table) for table in (paired, paired_spl) if table is not None]

    main_methods = [m for m in TABLE1_METHODS if m in summary]
    if main_methods:
        lines += ["## Methods", ""]
        lines += _table(
            ["Method", "Episodes", "Success (%)", "SPL (%)", "Soft SPL (%)", "DTG (m)", "LLM req/ep", "tokens/ep",
             "cached sets/ep", "turn-backs/ep", "score AUC", "within episodes", "Paper HM3D success / SPL",
             *delta_header],
            [[m, str(s["episodes"]), _percent(s["success"]), _percent(s["spl"]), _percent(s["soft_spl"]),
              _metres(s["dtg_m"]), f"{s['llm_requests_per_episode']:.1f}", f"{s['llm_tokens_per_episode']:.0f}",
              _cached(s), _turn_backs_text(s), _auc_text(s), _auc_text(s, "score_auc_within"),
              _paper(m, "success", "spl"), *delta(m)]
             for m in main_methods for s in [summary[m]]])
        lines.append("")

    others = [m for m in summary if m not in TABLE1_METHODS and m not in ABLATION_METHODS and not _is_sweep(m)]
    ablations = [m for m in ("lfg", *ABLATION_METHODS) if m in summary] + others
    if [m for m in ablations if m != "lfg"]:
        lines += ["## Ablations", ""]
        lines += _table(
            ["Method", "Episodes", "Success (%)", "SPL (%)", "LLM req/ep", "tokens/ep", "cached sets/ep",
             "turn-backs/ep", "score AUC", "within episodes", "Paper HM3D success (%)", *delta_header],
            [[m, str(s["episodes"]), _percent(s["success"]), _percent(s["spl"]),
              f"{s['llm_requests_per_episode']:.1f}", f"{s['llm_tokens_per_episode']:.0f}", _cached(s),
              _turn_backs_text(s), _auc_text(s), _auc_text(s, "score_auc_within"), _paper(m, "success"), *delta(m)]
             for m in ablations for s in [summary[m]]])
        lines.append("")

    sweep = [m for m in summary if _is_sweep(m)]
    if sweep:
        bases = {m.split("@", 1)[0]: None for m in sweep}
        order = list(bases)
        sweep.sort(key=lambda m: (order.index(m.split("@", 1)[0]),
                                  summary[m].get("cluster_threshold_m") or math.inf))
        lines += ["## Cluster threshold sweep", ""]
        lines += _table(
            ["Method", "Threshold (m)", "Episodes", "Success (%)", "SPL (%)", "Soft SPL (%)", "DTG (m)",
             "LLM req/ep", "score AUC", "within episodes", *delta_header],
            [[m, _threshold_text(s.get("cluster_threshold_m")), str(s["episodes"]), _percent(s["success"]),
              _percent(s["spl"]), _percent(s["soft_spl"]), _metres(s["dtg_m"]),
              f"{s['llm_requests_per_episode']:.1f}", _auc_text(s), _auc_text(s, "score_auc_within"), *delta(m)]
             for m in sweep for s in [summary[m]]])
        lines.append("")

    lines += [("cached sets/ep: cluster sets per episode answered from the LLM cache that all episodes share "
               "(no request sent). turn-backs/ep: how often the planner left a frontier target it had not reached "
               "for one behind the robot (the frontier was cleared from afar, or the heuristic changed its mind; "
               "older results do not count them, and where only some episodes do, their number is in brackets). "
               "score AUC: the chance that the planner ranks a cluster in a goal's room or within 3 m of a goal "
               "(the oracle's truth) above one that is not, over every cluster scored (0.5: the scores know "
               "nothing, 1: the oracle), with a bootstrap interval over houses; within episodes: the same over pairs "
               "of clusters of one episode only (the planner never compares clusters of different episodes)."), ""]
    if "hybrid" in summary or any(m.startswith("hybrid@") for m in summary):
        lines += [("hybrid runs as on the robot: steps never wait for the LLM. The planner's embedding scores "
                   "count from the first step and the LLM's replace them when they come, so its episodes depend "
                   "on how fast the model answers and do not repeat exactly."), ""]
    timed_out = _timed_out_text(summary)
    if timed_out:
        lines += [timed_out, ""]
    versions = {m: summary[m].get("code_versions", {}) for m in summary}
    if any(set(v) - {"unrecorded"} for v in versions.values()):
        lines += ["Code versions (episodes): " + "; ".join(
            f"{m} " + ", ".join(f"{version} ({n})" for version, n in v.items()) for m, v in versions.items()), ""]
    if delta_header:
        lines += [("Δ: difference over the episodes both methods ran (same house, episode and seed), in "
                   "percentage points: in success rate with Newcombe's 95% interval for paired proportions, in SPL "
                   "with a Student t interval on the per-episode differences; * marks an interval that excludes 0."),
                  ""]
    return "\n".join(lines)


def _record_order(methods: Iterable[str]) -> list[str]:
    """The record's method order: the paper's table 1, then its ablations, each with its threshold sweep."""
    order = [*TABLE1_METHODS, *ABLATION_METHODS]
    return sorted(dict.fromkeys(methods),
                  key=lambda m: (order.index(m.split("@")[0]) if m.split("@")[0] in order else len(order), m))


def worlds_table(worlds: dict[str, Sequence[dict]]) -> str:
    """One line per method over several worlds (the README's results table): success with its interval,
    SPL, the paired Δ against FBE with their intervals (* where 0 is outside) and the score AUC, per world."""
    per_world = {name: (summarise(rows), paired_differences(rows, metric="success"),
                        paired_differences(rows, metric="spl")) for name, rows in worlds.items()}
    methods = _record_order(m for summary, _, _ in per_world.values() for m in summary)
    header = ["method", "episodes"]
    for name in worlds:
        header += [f"{name}: success", "SPL", "Δ success", "Δ SPL", "score AUC"]
    lines = []
    for m in methods:
        counts = [str(summary[m]["episodes"]) if m in summary else "0" for summary, _, _ in per_world.values()]
        cells = [m, " + ".join(counts)]
        for summary, paired, paired_spl in per_world.values():
            if m not in summary:
                cells += [""] * 5
                continue
            s = summary[m]
            cells += [_percent(s["success"]), f"{100 * s['spl']['mean']:.1f}",
                      *(_delta(m, table) if m != "fbe" else "" for table in (paired, paired_spl)),
                      _auc_text(s) if s.get("score_auc") is not None else ""]
        lines.append(cells)
    timed_out = _timed_out_text({f"{m} ({name})": s for name, (summary, _, _) in per_world.items()
                                 for m, s in summary.items()})
    return "\n".join(_table(header, lines) + (["", timed_out] if timed_out else [])) + "\n"


TABLE_START = "<!-- record table: lfg eval-table, do not edit by hand -->"
TABLE_END = "<!-- end of record table -->"


def embed_table(path: Path, table: str) -> None:
    """Put `table` between the record-table markers of a markdown file (the README), so that the
    table people read is the one the committed rows give, rebuilt rather than typed."""
    text = path.read_text(encoding="utf-8")
    start, end = text.find(TABLE_START), text.find(TABLE_END)
    if start < 0 or end < start:
        raise EvalReportError("no_markers", f"{path} has no {TABLE_START} ... {TABLE_END} block to fill")
    body = text[:start] + TABLE_START + "\n" + table.rstrip("\n") + "\n" + text[end:]
    path.write_text(body, encoding="utf-8")


def _cached(s: dict) -> str:
    return f"{s.get('llm_cache_hits_per_episode', 0.0):.1f}"


def _turn_backs_text(s: dict) -> str:
    mean, counted = s.get("turn_backs_per_episode"), s.get("turn_backs_episodes", 0)
    if mean is None:
        return _MISSING
    return f"{mean:.1f}" if counted == s["episodes"] else f"{mean:.1f} ({counted})"


def _auc_text(s: dict, key: str = "score_auc") -> str:
    auc = s.get(key)
    return _MISSING if auc is None else f"{auc['mean']:.2f} [{auc['low']:.2f}, {auc['high']:.2f}]"


def _threshold_text(threshold: float | None) -> str:
    return _MISSING if threshold is None else f"{threshold:g}"


# ------------------------------------------------------------------------------------------------ plot


def _method_panels(count: int, title: str) -> tuple[Any, Any]:
    """Two panels side by side with one row per method, top to bottom in the report's order: horizontal bars
    keep every label readable, and the figure grows in height, not width, as methods are added."""
    fig, axes = plt.subplots(1, 2, sharey=True, figsize=(11.0, 1.6 + 0.38 * count))
    axes[0].set_yticks(np.arange(count))
    axes[0].invert_yaxis()
    if title:
        fig.suptitle(title)
    return fig, axes


def _method_labels(methods: Sequence[str], counts: Sequence[Sequence[int]]) -> list[str]:
    """Method names, with the episode counts (one per world) of those that have fewer than the most in
    some world: a partial sweep is visible as one."""
    most = max((max(c) for c in counts), default=0)
    return [m if min(c) == most else f"{m} ({' + '.join(map(str, c))} ep.)" for m, c in zip(methods, counts)]


def _save(fig: Any, out_png: Path, legend: dict[str, Any]) -> Path:
    if legend:  # below the panels, so it never hides a bar or its value
        fig.legend(list(legend.values()), list(legend), loc="lower center", ncol=len(legend), fontsize=8,
                   frameon=False)
    fig.tight_layout(rect=(0, 0.05 if legend else 0, 1, 1))
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png


def _legend_of(axes: Any) -> dict[str, Any]:
    legend: dict[str, Any] = {}
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        legend.update(zip(labels, handles))
    return legend


def plot_summary(summary: dict[str, dict], out_png: Path, *, title: str = "") -> Path:
    """Success and SPL per method, side by side, so a glance shows both the gain and its uncertainty."""
    if not summary:
        raise EvalReportError("empty", "no methods to plot")
    methods = list(summary)
    rows = np.arange(len(methods))
    fig, axes = _method_panels(len(methods), title)
    axes[0].set_yticklabels(_method_labels(methods, [[summary[m]["episodes"]] for m in methods]))
    for ax, metric, label in ((axes[0], "success", "Success (%)"), (axes[1], "spl", "SPL (%)")):
        means = np.array([100 * summary[m][metric]["mean"] for m in methods])
        lows = np.array([100 * summary[m][metric]["low"] for m in methods])
        highs = np.array([100 * summary[m][metric]["high"] for m in methods])
        errors = np.vstack([np.clip(means - lows, 0, None), np.clip(highs - means, 0, None)])
        ax.barh(rows, means, xerr=errors, capsize=3, color="tab:blue", alpha=0.75, label="ours (95% CI)")
        for y, mean, high in zip(rows, means, highs):
            ax.text(high + 1.0, y, f"{mean:.1f}", ha="left", va="center", fontsize=8)
        paper = [(y, PAPER_HM3D[m][metric]) for y, m in zip(rows, methods) if metric in PAPER_HM3D.get(m, {})]
        if paper:
            ys, xs = zip(*paper)
            ax.scatter(xs, ys, marker="D", s=28, color="tab:red", zorder=3, label="paper (HM3D)")
        ax.set_xlabel(label)
        ax.set_xlim(0, min(115.0, max(float(highs.max()) + 12.0, 20.0)))
        ax.grid(axis="x", alpha=0.3)
    return _save(fig, out_png, _legend_of(axes))


_PAIRED_STYLE = {"gain": ("tab:green", "gain beyond its interval"), "loss": ("tab:red", "loss beyond its interval"),
                 "neither": ("tab:gray", "interval includes 0")}
_WORLD_MARKERS = ("o", "s", "^", "D")


def plot_paired(summary: dict[str, dict], paired: dict[str, Interval], paired_spl: dict[str, Interval],
                out_png: Path, *, title: str = "") -> Path:
    """The paired differences against FBE with their intervals, the figures that answer the benchmark's
    question: a method helps only where its whole interval lies right of the zero line."""
    methods = [m for m in paired if m in paired_spl]
    return _plot_paired_worlds({"": (summary, paired, paired_spl)}, methods, out_png, title)


def plot_worlds(worlds: dict[str, Sequence[dict]], out_png: Path, *, title: str = "") -> Path:
    """The record table's paired Δ success and Δ SPL against FBE, one marker shape per world: the README's
    answer to whether a scorer helps, at a glance."""
    per_world = {name: (summarise(rows), paired_differences(rows, metric="success"),
                        paired_differences(rows, metric="spl")) for name, rows in worlds.items()}
    methods = _record_order(m for _, paired, _ in per_world.values() for m in paired)
    return _plot_paired_worlds(per_world, methods, out_png, title)


def _plot_paired_worlds(per_world: dict[str, tuple[dict[str, dict], dict[str, Interval], dict[str, Interval]]],
                        methods: Sequence[str], out_png: Path, title: str) -> Path:
    if not methods:
        raise EvalReportError("empty", "no paired differences against FBE to plot")
    if len(per_world) > len(_WORLD_MARKERS):
        raise EvalReportError("too_many_worlds", f"at most {len(_WORLD_MARKERS)} worlds fit one plot")
    fig, axes = _method_panels(len(methods), title)
    counts = [[summary[m]["episodes"] if m in summary else 0 for summary, _, _ in per_world.values()]
              for m in methods]
    axes[0].set_yticklabels(_method_labels(methods, counts))
    spread = 0.36 if len(per_world) > 1 else 0.0  # the worlds' markers side by side within a method's row
    offsets = np.linspace(-spread / 2, spread / 2, len(per_world))
    for (_, paired, paired_spl), offset, marker in zip(per_world.values(), offsets, _WORLD_MARKERS):
        for ax, table in ((axes[0], paired), (axes[1], paired_spl)):
            _draw_paired(ax, table, methods, offset, marker)
    for ax, metric in zip(axes, ("success", "SPL")):
        ax.axvline(0.0, color="black", linewidth=0.8)
        ax.set_xlabel(f"Δ {metric} vs FBE (points)")
        ax.grid(axis="x", alpha=0.3)
    legend = {label: matplotlib.lines.Line2D([], [], color=colour, marker="o", linestyle="",
                                             mfc="white" if kind == "neither" else colour)
              for kind, (colour, label) in _PAIRED_STYLE.items()}
    if len(per_world) > 1:
        legend.update({name: matplotlib.lines.Line2D([], [], color="black", marker=marker, linestyle="", mfc="white")
                       for name, marker in zip(per_world, _WORLD_MARKERS)})
    return _save(fig, out_png, legend)


def _draw_paired(ax: Any, table: dict[str, Interval], methods: Sequence[str], offset: float, marker: str) -> None:
    """One marker and interval per method in `table` (row i for methods[i]), filled and coloured where the
    interval excludes 0."""
    for y, method in enumerate(methods):
        interval = table.get(method)
        if interval is None:
            continue
        kind = "gain" if interval.low > 0 else "loss" if interval.high < 0 else "neither"
        colour = _PAIRED_STYLE[kind][0]
        ax.errorbar(100 * interval.mean, y + offset, xerr=[[100 * (interval.mean - interval.low)],
                                                           [100 * (interval.high - interval.mean)]],
                    fmt=marker, markersize=5, capsize=2, color=colour, mfc="white" if kind == "neither" else colour)


# ------------------------------------------------------------------------------------ episode by episode

def episode_outcomes(rows: Sequence[dict], baseline: str = "fbe") -> dict[str, dict[str, Any]]:
    """Which shared episodes each method turned from the baseline's failure into a success (won) and back
    (lost), and how many ended after the same steps and path length (`identical`): the counts behind a Δ success, which say whether a
    gain is a few episodes changing hands or many.

    `baseline_turn_backs_won` / `_lost`: the baseline's mean turn-backs in those episodes (None without any
    or where the rows do not count them), to see whether the episodes that change hands are its wandering ones.
    `sign_test_p`: the exact two-sided McNemar p of won against lost (None if no episode changed hands): how
    often a fair coin deciding each changed episode would give a split at least this uneven.
    """
    per_method = _episodes_by_method(rows)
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


def _mean_of(episodes: dict[tuple[str, str, int], dict], keys: Sequence[tuple[str, str, int]],
             name: str) -> float | None:
    values = [float(episodes[k][name]) for k in keys if episodes[k].get(name) is not None]
    return float(np.mean(values)) if values else None


def outcome_spread(rows: Sequence[dict], methods: Sequence[str]) -> dict[str, Any]:
    """Over the episodes every listed method ran: how many end the same way for all (all succeed, all fail)
    and how many not. Where uninformed scores (random) already split many episodes, a success gap of a
    few points between methods is a draw over those episodes, not a property of the scores."""
    per_method = _episodes_by_method(rows)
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
    return "\n".join(_table(
        ["method", "episodes", f"won vs {baseline}", "lost", "sign test p", "houses won", "identical",
         f"{baseline} turn-backs in won", "in lost"],
        [[m, str(o["episodes"]), str(o["won"]), str(o["lost"]), figure(o["sign_test_p"], 2), str(o["houses_won"]),
          str(o["identical"]), figure(o["baseline_turn_backs_won"], 1), figure(o["baseline_turn_backs_lost"], 1)]
         for m, o in outcomes.items()])) + "\n"


# ---------------------------------------------------------------------------------------------- report


def merge_results(sources: Sequence[tuple[Path, dict[str, str]]]) -> list[dict]:
    """The rows of several results files as one run, each file's methods renamed as its mapping says
    (runs made with different settings keep apart). A method's episode found in more than one file
    counts once: the last file's row, as a rerun would."""
    merged: dict[tuple[str, tuple[str, str, int]], dict] = {}
    for path, renames in sources:
        path = Path(path)
        if not path.is_file():
            raise EvalReportError("missing", f"{path} does not exist")
        for index, row in enumerate(load_results(path)):
            method = str(_field(row, "method", index))
            row = {**row, "method": renames.get(method, method)}
            key = (row["method"], _episode_key(row, index))
            merged.pop(key, None)  # re-inserted: a later file's row also takes the later place
            merged[key] = row
    return list(merged.values())


def write_report(results_path: Path, out_dir: Path, *, title: str) -> dict:
    """summary.json, summary.md and summary.png from one results.jsonl."""
    rows = load_results(Path(results_path))
    if not rows:
        raise EvalReportError("empty", f"{results_path} holds no episodes")
    return write_report_rows(rows, out_dir, title=title)


def write_report_rows(rows: Sequence[dict], out_dir: Path, *, title: str) -> dict:
    """The report of rows from any source (one run's results.jsonl or several merged)."""
    if not rows:
        raise EvalReportError("empty", "no episodes to report on")
    summary = summarise(rows)
    paired = paired_differences(rows, baseline="fbe", metric="success")
    paired_spl = paired_differences(rows, baseline="fbe", metric="spl")
    world = ", ".join(dict.fromkeys(str(row["world"]) for row in rows if row.get("world")))
    report = {"title": title, "world": world, "episodes": len(rows), "methods": summary,
              "paired_vs_fbe": {method: interval.as_dict() for method, interval in paired.items()},
              "paired_spl_vs_fbe": {method: interval.as_dict() for method, interval in paired_spl.items()}}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    has_fbe = "fbe" in summary
    markdown = markdown_summary(summary, title=title, paired=paired if has_fbe else None, world=world,
                                paired_spl=paired_spl if has_fbe else None)
    (out_dir / "summary.md").write_text(markdown, encoding="utf-8")
    plot_summary(summary, out_dir / "summary.png", title=title)
    if has_fbe and paired:
        plot_paired(summary, paired, paired_spl, out_dir / "paired.png", title=f"{title}: paired differences against FBE")
    return report


# ----------------------------------------------------------------------------------------------- speed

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
