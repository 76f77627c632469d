"""The curve of `lfg eval-curve`: each method's paired Δ success and Δ SPL against FBE, placed at its scorer's
score AUC, per world and planner rule. It answers how good a scorer must be before LFG pays, and what a bad one
costs (docs/evaluation.md, "The curve: how good must a scorer be").

Scorers of known quality sit at the AUC they were built for: `random` at 0.5, `oracle@aucA` at A, the
`anti-oracle` at its target, the oracle at 1; together, at the default cluster threshold, they draw one line per
rule. Every other scorer (embedding, hybrid, a threshold variant) is a point beside the lines, at the AUC that
`lfg score-auc` measured for it, path aside. The rule of a row is its label's `+RULE`; the rows do not record the
planner's setting, so a label without one ran under the default rule. FBE ignores the scores, so its rows are
the baseline of every rule.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab.eval.jobs import DEFAULT_RULE, EvalError, EvalMethod, parse_methods
from lab.eval.results import EvalReportError, episode_key, episodes_by_method
from lab.eval.stats import Interval, paired_differences
from lab.eval.tables import markdown_table
from lab.methods import METHODS, ORACLE_METHODS, ORACLES
from services.planner.scoring import RULES

BASELINE = "fbe"
CHANCE_AUC = 0.5
METRICS = ("success", "spl")
_MISSING = "—"
_LINE_SCORERS = ("random", *ORACLES)  # scores of known quality that differ in knowledge alone
_NOTES = ("AUC: the scorer's pooled score AUC. A single figure is the AUC a scorer of known quality was built for "
          "(random 0.5, oracle@aucA A, the anti-oracle its target, the oracle 1); one with an interval was measured "
          "by `lfg score-auc` on cluster sets no path chose. Δ: the paired difference against FBE on the episodes "
          "both ran, in points, with its 95% interval (Newcombe's for success, t for SPL, widened by a bootstrap "
          "over houses where a house holds several episodes); * marks an interval that excludes 0. n pairs: the "
          "shared episodes. The rule is the label's +RULE, else the default one.")

# what `lfg score-auc` measured: the pooled AUC per (world, scorer label); world None applies to every world
MeasuredAuc = dict[tuple[str | None, str], Interval]


@dataclass(frozen=True)
class CurvePoint:
    """One method of one world: its paired differences against FBE and where it sits on the AUC axis."""

    world: str
    rule: str
    method: str  # the results' label, e.g. "oracle@auc0.7+robust"
    scorer: str  # the label without its +RULE, e.g. "oracle@auc0.7"
    auc: Interval | None  # a known scorer's target (low = high = mean) or a measured AUC; None: unknown
    on_line: bool  # a scorer of known quality at the default cluster threshold: a point of its rule's line
    pairs: int  # episodes shared with FBE
    success: Interval | None  # None: fewer than 2 shared episodes
    spl: Interval | None

    @property
    def note(self) -> str:
        """Why the point is missing from the line or the plot, if it is."""
        if self.pairs < 2:
            return f"{self.pairs} episode{'s' if self.pairs != 1 else ''} shared with FBE (2 needed)"
        return "no AUC (give --auc with a line of `lfg score-auc`)" if self.auc is None else ""

    def as_dict(self) -> dict[str, Any]:
        return {"world": self.world, "rule": self.rule, "method": self.method, "scorer": self.scorer,
                "auc": _as_dict(self.auc), "on_line": self.on_line, "pairs": self.pairs,
                "success": _as_dict(self.success), "spl": _as_dict(self.spl), "note": self.note}


@dataclass(frozen=True)
class RuleLine:
    """What one rule's line says for one metric in one world."""

    world: str
    rule: str
    metric: str
    points: int  # line points with an interval
    lowest_auc: float | None  # the line's left end
    monotone: bool | None  # the mean Δ never falls as the AUC rises; None below 2 points
    break_even_auc: float | None  # from this AUC on the line (interpolated) stays above 0; None: never
    sure_gain_auc: float | None  # from this point's AUC on, every point's interval lies above 0; None: never

    def as_dict(self) -> dict[str, Any]:
        return {"world": self.world, "rule": self.rule, "metric": self.metric, "points": self.points,
                "lowest_auc": self.lowest_auc, "monotone": self.monotone, "break_even_auc": self.break_even_auc,
                "sure_gain_auc": self.sure_gain_auc}


def _as_dict(interval: Interval | None) -> dict[str, float] | None:
    return None if interval is None else interval.as_dict()


# ------------------------------------------------------------------------------------------------ labels


def split_rule(label: str) -> tuple[str, str]:
    """(scorer label, planner rule) of a method label: "random+robust" -> ("random", "robust")."""
    scorer, sep, rule = label.rpartition("+")
    return (scorer, rule) if sep and rule in RULES else (label, DEFAULT_RULE)


def _parsed(scorer: str) -> EvalMethod | None:
    try:
        return parse_methods(scorer)[0]
    except EvalError:  # a renamed method (random-s1), not one `lfg eval` knows: a scorer of unknown quality
        return None


def known_auc(scorer: str) -> float | None:
    """The AUC a scorer of known quality was built for, whatever its cluster threshold; None for the others."""
    parsed = _parsed(scorer)
    if parsed is None:
        return None
    if parsed.name in ORACLES:
        return 1.0 if parsed.target_auc is None else parsed.target_auc
    chosen = METHODS[parsed.name]
    return CHANCE_AUC if chosen.variant == "random" else None


def on_line(scorer: str) -> bool:
    """Whether the scorer is one of the line's: random or an oracle of the truth's kind (pos and neg), at the
    default cluster threshold, so that the line's points differ in what the scores know and nothing else."""
    parsed = _parsed(scorer)
    return (parsed is not None and parsed.name in _LINE_SCORERS and parsed.cluster_threshold_m is None
            and (parsed.name not in ORACLE_METHODS or ORACLE_METHODS[parsed.name].negatives))


def load_measured_auc(paths: Iterable[Path]) -> MeasuredAuc:
    """The pooled AUC of each line `lfg score-auc` printed ({"method", "world", "score_auc": {mean, low, high}});
    a bare number or a "pooled" key is taken too. A later line for the same world and method wins."""
    measured: MeasuredAuc = {}
    for path in paths:
        for number, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
                auc = entry.get("score_auc", entry.get("pooled"))
                method = str(entry["method"])
            except (json.JSONDecodeError, AttributeError, KeyError):
                raise EvalReportError("malformed_auc", f"{path}: line {number} is not a line of lfg score-auc") \
                    from None
            if auc is None:  # no cluster of both kinds: nothing measured
                continue
            interval = Interval(float(auc), float(auc), float(auc)) if isinstance(auc, (int, float)) else \
                Interval(float(auc["mean"]), float(auc["low"]), float(auc["high"]))
            measured[(entry.get("world"), method)] = interval
    return measured


def _auc_of(scorer: str, world: str, measured: MeasuredAuc) -> Interval | None:
    target = known_auc(scorer)
    if target is not None:
        return Interval(target, target, target)
    return measured.get((world, scorer), measured.get((None, scorer)))


# ------------------------------------------------------------------------------------------------ points


def curve_points(rows: Sequence[dict], measured: MeasuredAuc | None = None, *,
                 shared_only: bool = False) -> list[CurvePoint]:
    """Every method but FBE in every world, with its paired Δ against FBE on the same jobs and its AUC; with
    `shared_only`, on the episodes every method of the world ran, so that the points differ in the scorer alone."""
    points = []
    worlds = _by_world(rows)
    for world, group in worlds.items():
        if shared_only:
            group = _shared_episodes(group)
        figures = {metric: paired_differences(group, baseline=BASELINE, metric=metric) for metric in METRICS}
        episodes = episodes_by_method(group, needed=METRICS)
        reference = episodes.get(BASELINE, {})
        for method, keyed in episodes.items():
            if method == BASELINE:
                continue
            scorer, rule = split_rule(method)
            points.append(CurvePoint(world, rule, method, scorer, _auc_of(scorer, world, measured or {}),
                                     on_line(scorer), sum(1 for key in keyed if key in reference),
                                     figures["success"].get(method), figures["spl"].get(method)))
    if points and all(p.pairs < 2 for p in points):
        raise EvalReportError("no_pairs", f"no method shares 2 episodes with {BASELINE!r} in any world: "
                                          + ", ".join(sorted({f"{p.method} ({p.world})" for p in points})))
    return sorted(points, key=lambda p: (list(worlds).index(p.world), *_order(p)))


def _by_world(rows: Sequence[dict]) -> dict[str, list[dict]]:
    """Rows per world; FBE under a +RULE is FBE (it ignores the scores, so it is every rule's baseline)."""
    worlds: dict[str, list[dict]] = {}
    for row in rows:
        if split_rule(str(row.get("method", "")))[0] == BASELINE:
            row = {**row, "method": BASELINE}
        worlds.setdefault(str(row.get("world") or "unknown"), []).append(row)
    return worlds


def _shared_episodes(rows: Sequence[dict]) -> list[dict]:
    """The rows of the episodes that every method of `rows` ran."""
    keyed = [(episode_key(row, index), row) for index, row in enumerate(rows)]
    per_method: dict[str, set] = {}
    for key, row in keyed:
        per_method.setdefault(str(row["method"]), set()).add(key)
    shared = set.intersection(*per_method.values()) if per_method else set()
    return [row for key, row in keyed if key in shared]


def _order(p: CurvePoint) -> tuple:
    rule = list(RULES).index(p.rule) if p.rule in RULES else len(RULES)
    return rule, not p.on_line, p.auc is None, p.auc.mean if p.auc else 0.0, p.method


# ------------------------------------------------------------------------------------------------- lines


def rule_lines(points: Sequence[CurvePoint]) -> list[RuleLine]:
    """Per world, rule and metric: whether the line rises with the AUC, and from which AUC it pays."""
    lines: list[RuleLine] = []
    groups: dict[tuple[str, str], list[CurvePoint]] = {}
    for p in points:
        if p.on_line and p.auc is not None:
            groups.setdefault((p.world, p.rule), []).append(p)
    for (world, rule), group in groups.items():
        for metric in METRICS:
            line = sorted(((p.auc.mean, getattr(p, metric)) for p in group if getattr(p, metric) is not None),
                          key=lambda point: point[0])
            lines.append(RuleLine(world, rule, metric, len(line), line[0][0] if line else None, monotone(line),
                                  break_even(line), sure_gain(line)))
    return lines


def monotone(line: Sequence[tuple[float, Interval]]) -> bool | None:
    """Whether the mean Δ never falls from one point to the next, in AUC order; None with fewer than 2 points."""
    if len(line) < 2:
        return None
    return all(b.mean >= a.mean for (_, a), (_, b) in zip(line, line[1:]))


def break_even(line: Sequence[tuple[float, Interval]]) -> float | None:
    """The AUC from which on the line's mean Δ stays above 0, interpolated between the points either side of
    its last crossing; the lowest AUC if it never falls to 0, None if it ends at or below 0."""
    if not line or line[-1][1].mean <= 0:
        return None
    last = max((i for i, (_, d) in enumerate(line) if d.mean <= 0), default=None)
    if last is None:
        return line[0][0]
    (x0, d0), (x1, d1) = line[last], line[last + 1]
    return x0 + (0.0 - d0.mean) * (x1 - x0) / (d1.mean - d0.mean)


def sure_gain(line: Sequence[tuple[float, Interval]]) -> float | None:
    """The lowest AUC from which on every point's interval lies above 0 (a gain beyond doubt); None if the
    highest point's does not."""
    found = None
    for auc, delta in reversed(line):
        if delta.low <= 0:
            break
        found = auc
    return found


# ---------------------------------------------------------------------------------------------- markdown


def curve_table(points: Sequence[CurvePoint]) -> str:
    """The markdown table: one line per world, rule and method."""
    return "\n".join(markdown_table(
        ["world", "rule", "method", "AUC", "n pairs", "Δ success [95% CI]", "Δ SPL [95% CI]"],
        [[p.world, p.rule, p.method, _auc_text(p), str(p.pairs), _delta_text(p.success), _delta_text(p.spl)]
         for p in points])) + "\n"


def curve_markdown(points: Sequence[CurvePoint], lines: Sequence[RuleLine], *, title: str) -> str:
    """curve.md: the table, what each rule's line says, the points left out and how to read the columns."""
    text = [f"# {title}", "", curve_table(points).rstrip("\n"), ""]
    spl_lines = [line for line in lines if line.metric == "spl"]
    if spl_lines:
        text += ["Δ SPL along each rule's line (the scorers of known quality):", ""]
        text += [f"- {line_text(line)}" for line in spl_lines] + [""]
    left_out = [p for p in points if p.note]
    if left_out:
        text += ["Not drawn: " + "; ".join(f"{p.method} ({p.world}): {p.note}" for p in left_out) + ".", ""]
    return "\n".join(text + [_NOTES, ""])


def line_text(line: RuleLine) -> str:
    """One sentence on one rule's line: whether it rises with the AUC, where it breaks even and where it pays."""
    head = f"{line.world}, {line.rule} rule ({line.points} points): "
    if line.points < 2:
        return head + "too few points for a line."
    shape = "never falls as the AUC rises" if line.monotone else "falls somewhere as the AUC rises"
    even = ("ends at or below 0" if line.break_even_auc is None
            else f"lies above 0 from its lowest AUC ({line.lowest_auc:.2f}) on"
            if line.break_even_auc == line.lowest_auc else f"breaks even at AUC {line.break_even_auc:.2f}")
    sure = ("no gain beyond its interval at the top" if line.sure_gain_auc is None
            else f"gains beyond their intervals from AUC {line.sure_gain_auc:.2f} on")
    return head + f"{shape}; {even}; {sure}."


def curve_json(points: Sequence[CurvePoint], lines: Sequence[RuleLine]) -> dict[str, Any]:
    return {"baseline": BASELINE, "points": [p.as_dict() for p in points], "lines": [line.as_dict() for line in lines]}


def _auc_text(p: CurvePoint) -> str:
    if p.auc is None:
        return _MISSING
    if p.auc.low == p.auc.high == p.auc.mean:
        return f"{p.auc.mean:.2f}"
    return f"{p.auc.mean:.2f} [{p.auc.low:.2f}, {p.auc.high:.2f}]"


def _delta_text(interval: Interval | None) -> str:
    if interval is None:
        return _MISSING
    marker = "*" if interval.excludes_zero() else ""
    return f"{100 * interval.mean:+.1f} [{100 * interval.low:.1f}, {100 * interval.high:.1f}]{marker}"
