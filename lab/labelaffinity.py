"""Do an LLM scorer's votes follow the labels or the list? A study of cached answers, for `lfg llm-affinity`.

The score audit says whether a method's scores point at the goal; it cannot say why they do not. Here
each cached answer's clusters are split by their labels alone: a cluster is on the goal's side when
one of its labels is placed by the house generator's recipes mostly in rooms that hold the goal (a
nightstand for a bed). Comparing the votes of the two sides, first as they stand, then only between
clusters shown at the same place of a set of the same size, separates meaning from place: clusters
are listed alphabetically, so a model that favours a place favours whichever labels sort there.
The recipes describe generated houses; for Gibson caches they are only a proxy for where things are.
This is a report tool, like the oracle: no method sees these tables.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from services.llm.cache import cached_rows
from services.sim.generator import ROOM_RECIPES

GOAL_SIDE_AFFINITY = 0.5


def recipe_placements() -> dict[str, dict[str, float]]:
    """label -> room type -> the chance the generator's recipe for that room places one (chairs at tables too)."""
    placements: dict[str, dict[str, float]] = defaultdict(dict)
    for room, rules in ROOM_RECIPES.items():
        for rule in rules:
            found = [(rule.category, rule.probability)] + ([("chair", rule.probability)] if rule.chairs[1] else [])
            for label, chance in found:
                placements[label][room] = max(placements[label].get(room, 0.0), chance)
    return dict(placements)


def label_affinity(label: str, goal: str, placements: dict[str, dict[str, float]]) -> float | None:
    """How far the rooms that hold `label` also hold `goal`, in [0, 1]; None for a label the recipes lack."""
    rooms = placements.get(label)
    if not rooms:
        return None
    goal_rooms = placements.get(goal, {})
    return sum(chance * goal_rooms.get(room, 0.0) for room, chance in rooms.items()) / sum(rooms.values())


def _weighted_gap(weights: np.ndarray, goal_side: np.ndarray, pos: np.ndarray,
                  cells: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """(raw, within-cell) mean pos of the goal side minus the other side, one value per row of `weights`.

    Within cells, each cell's gap is weighted by n1 n0 / (n1 + n0), the weight that makes the pooled gap
    least noisy when both sides' votes are equally spread (the Mantel-Haenszel choice).
    """
    indicator = np.zeros((len(cells), n_cells))
    indicator[np.arange(len(cells)), cells] = 1.0
    side = goal_side.astype(float)
    n1, n0 = (weights * side) @ indicator, (weights * (1 - side)) @ indicator
    s1, s0 = (weights * side * pos) @ indicator, (weights * (1 - side) * pos) @ indicator
    with np.errstate(invalid="ignore", divide="ignore"):
        raw = s1.sum(axis=1) / n1.sum(axis=1) - s0.sum(axis=1) / n0.sum(axis=1)
        both = (n1 > 0) & (n0 > 0)
        w = np.where(both, n1 * n0 / np.where(both, n1 + n0, 1.0), 0.0)
        gap = np.where(both, s1 / np.where(both, n1, 1.0) - s0 / np.where(both, n0, 1.0), 0.0)
        within = (w * gap).sum(axis=1) / w.sum(axis=1)
    return raw, within


def affinity_study(path: Path, threshold: float = GOAL_SIDE_AFFINITY, resamples: int = 1000,
                   seed: int = 0) -> list[dict[str, Any]]:
    """Per variant: the goal side's mean pos minus the other side's, raw and at equal place, with 95% intervals.

    Only sets of two or more clusters holding both sides count, and in them only clusters with a label
    the recipes know and a pos vote. The intervals resample whole sets (bootstrap, `resamples` draws).
    """
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold must lie in (0, 1], got {threshold}")
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    placements = recipe_placements()
    by_variant: dict[str, list[tuple[int, tuple[int, int], bool, float, float]]] = defaultdict(list)
    sets: dict[str, int] = defaultdict(int)
    for variant, goal, clusters, text in cached_rows(path, "variant, goal, clusters, answer"):
        shown = json.loads(clusters)
        pos = json.loads(text).get("pos") or []
        if len(shown) < 2 or len(pos) != len(shown):
            continue
        kept = []
        for place, (description, vote) in enumerate(zip(shown, pos)):
            known = [a for a in (label_affinity(label.strip(), goal, placements) for label in description.split(","))
                     if a is not None]
            if known and vote is not None:
                kept.append(((len(shown), place), max(known) >= threshold, float(vote), place / (len(shown) - 1)))
        if len({goal_side for _, goal_side, _, _ in kept}) < 2:
            continue
        by_variant[variant].extend((sets[variant], *item) for item in kept)
        sets[variant] += 1
    rng = np.random.default_rng(seed)
    lines = []
    for variant in sorted(by_variant):
        rows = by_variant[variant]
        set_of = np.array([r[0] for r in rows])
        cell_ids: dict[tuple[int, int], int] = {}
        cells = np.array([cell_ids.setdefault(r[1], len(cell_ids)) for r in rows])
        goal_side = np.array([r[2] for r in rows])
        pos = np.array([r[3] for r in rows])
        place = np.array([r[4] for r in rows])
        n_sets = sets[variant]
        (raw,), (within,) = _weighted_gap(np.ones((1, len(rows))), goal_side, pos, cells, len(cell_ids))
        draws = rng.multinomial(n_sets, np.full(n_sets, 1.0 / n_sets), size=resamples)[:, set_of]
        raw_draws, within_draws = _weighted_gap(draws.astype(float), goal_side, pos, cells, len(cell_ids))
        lines.append({"variant": variant, "sets": n_sets, "goal_side_clusters": int(goal_side.sum()),
                      "other_clusters": int((~goal_side).sum()),
                      "goal_side_place": _rounded(place[goal_side].mean()),
                      "other_place": _rounded(place[~goal_side].mean()),
                      "goal_side_pos": _rounded(pos[goal_side].mean()), "other_pos": _rounded(pos[~goal_side].mean()),
                      "gap": _rounded(raw), "gap_ci": _interval(raw_draws),
                      "gap_at_equal_place": _rounded(within), "gap_at_equal_place_ci": _interval(within_draws)})
    return lines


def _rounded(value: float) -> float | None:
    return round(float(value), 3) if np.isfinite(value) else None


def _interval(values: np.ndarray) -> list[float | None]:
    """The 95% percentile interval of the finite draws."""
    values = values[np.isfinite(values)]
    return [round(float(q), 3) for q in np.quantile(values, [0.025, 0.975])] if len(values) else [None, None]
