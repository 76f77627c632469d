"""The statistics of `lfg eval`'s reports: means with 95% intervals, paired gains over a baseline with a
bootstrap over houses, and how well a scorer ranks the clusters it scored (score AUC)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import stats

from lab.eval.results import EvalReportError, episodes_by_method, field
from shared.config import PlannerSettings

_Z95 = float(stats.norm.ppf(0.975))
_W_POS = float(PlannerSettings.model_fields["w_pos"].default)
_W_NEG = float(PlannerSettings.model_fields["w_neg"].default)


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float  # 95% confidence interval

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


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


# ------------------------------------------------------------------------------------ paired differences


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
                  for method, episodes in episodes_by_method(rows, needed=(metric,)).items()}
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


# -------------------------------------------------------------------------------------------- score AUC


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
            by_house.setdefault(str(field(row, "house", index)), []).append(audit)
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
