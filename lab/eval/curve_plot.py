"""The figure of `lfg eval-curve` (curve.png): Δ SPL and Δ success against FBE as a function of the scorer's AUC,
one panel per metric and world, one line per planner rule through the scorers of known quality, and the other
scorers as labelled points beside the lines."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.lines
import matplotlib.pyplot as plt
import numpy as np

from lab.eval.curve import CHANCE_AUC, CurvePoint
from lab.eval.results import EvalReportError
from lab.eval.stats import Interval

_RULE_COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown")
_PANELS = (("spl", "Δ SPL vs FBE (points)"), ("success", "Δ success vs FBE (points)"))
_RULE_SPREAD = 0.008  # the rules' points side by side at one AUC, so that their intervals do not hide each other
_OTHERS_STEP = 0.012  # between the points off the line at one AUC


def plot_curve(points: Sequence[CurvePoint], out_png: Path, *, title: str = "") -> Path:
    """Δ SPL (top) and Δ success (bottom) against the scorer's AUC, a column per world: where a rule's line
    crosses 0 is how good a scorer must be before it pays, and its left end what a wrong one costs."""
    drawn = [p for p in points if p.auc is not None and p.success is not None and p.spl is not None]
    if not drawn:
        raise EvalReportError("empty", "no method with an AUC and paired differences against FBE to plot")
    worlds = list(dict.fromkeys(p.world for p in drawn))
    rules = list(dict.fromkeys(p.rule for p in drawn))
    colours = {rule: _RULE_COLOURS[i % len(_RULE_COLOURS)] for i, rule in enumerate(rules)}
    offsets = {rule: (i - (len(rules) - 1) / 2) * _RULE_SPREAD for i, rule in enumerate(rules)}
    fig, axes = plt.subplots(len(_PANELS), len(worlds), sharex=True, squeeze=False,
                             figsize=(1.5 + 5.0 * len(worlds), 8.0))
    for column, world in enumerate(worlds):
        for row, (metric, label) in enumerate(_PANELS):
            ax = axes[row][column]
            here = [p for p in drawn if p.world == world]
            for rule in rules:
                _draw_line(ax, [p for p in here if p.on_line and p.rule == rule], metric, offsets[rule], colours[rule])
            _draw_others(ax, [p for p in here if not p.on_line], metric, offsets, colours)
            ax.axhline(0.0, color="black", linewidth=0.8)
            ax.axvline(CHANCE_AUC, color="tab:gray", linewidth=0.8, linestyle=":")
            ax.grid(alpha=0.3)
            ax.set_ylabel(label)
            if row == 0:
                ax.set_title(world)
            if row == len(_PANELS) - 1:
                ax.set_xlabel("scorer AUC (pooled)")
    if title:
        fig.suptitle(title)
    return _save(fig, out_png, _legend(rules, colours, any(not p.on_line for p in drawn)), columns=2 * len(worlds))


def _draw_line(ax: Any, line: Sequence[CurvePoint], metric: str, offset: float, colour: str) -> None:
    """A rule's line through its points in AUC order, with their intervals."""
    if not line:
        return
    line = sorted(line, key=lambda p: p.auc.mean)
    xs = np.array([p.auc.mean for p in line]) + offset
    means, errors = _points([getattr(p, metric) for p in line])
    ax.errorbar(xs, means, yerr=errors, fmt="-o", markersize=5, capsize=3, color=colour, linewidth=1.4)


def _draw_others(ax: Any, others: Sequence[CurvePoint], metric: str, offsets: dict[str, float],
                 colours: dict[str, str]) -> None:
    """The scorers off the lines: a hollow diamond each in its rule's colour, with its AUC's interval when it was
    measured, named. Those at one AUC (random@2m, greedy-random; one scorer under two rules) step apart, and
    their names alternate sides."""
    seen: dict[float, int] = {}
    for p in others:
        index = seen[p.auc.mean] = seen.get(p.auc.mean, -1) + 1
        x = p.auc.mean + offsets[p.rule] + (index + 1) * _OTHERS_STEP  # right of the lines' points at that AUC
        means, errors = _points([getattr(p, metric)])
        ax.errorbar(x, means, yerr=errors, xerr=[[p.auc.mean - p.auc.low], [p.auc.high - p.auc.mean]], fmt="D",
                    markersize=6, capsize=2, color=colours[p.rule], mfc="white")
        ax.annotate(p.scorer, (x, means[0]), xytext=(5 if index % 2 == 0 else -5, 4), textcoords="offset points",
                    ha="left" if index % 2 == 0 else "right", fontsize=8, color=colours[p.rule])


def _points(intervals: Sequence[Interval]) -> tuple[np.ndarray, np.ndarray]:
    """Means and error bars in points (percent) of a column of intervals."""
    means = np.array([100 * i.mean for i in intervals])
    errors = np.array([[100 * (i.mean - i.low) for i in intervals], [100 * (i.high - i.mean) for i in intervals]])
    return means, np.clip(errors, 0, None)


def _legend(rules: Sequence[str], colours: dict[str, str], others: bool) -> dict[str, Any]:
    legend: dict[str, Any] = {f"{rule} rule (scorers of known quality)": matplotlib.lines.Line2D(
        [], [], color=colours[rule], marker="o") for rule in rules}
    if others:
        legend["other scorers, named"] = matplotlib.lines.Line2D([], [], color="black", marker="D", mfc="white",
                                                                 linestyle="")
    legend[f"chance (AUC {CHANCE_AUC})"] = matplotlib.lines.Line2D([], [], color="tab:gray", linestyle=":")
    return legend


def _save(fig: Any, out_png: Path, legend: dict[str, Any], columns: int) -> Path:
    # below the panels, as in the reports' figures, so it never hides a point
    fig.legend(list(legend.values()), list(legend), loc="lower center", ncol=min(len(legend), columns), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png
