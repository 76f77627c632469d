"""The figures of `lfg eval`'s reports: success and SPL per method (summary.png), the paired differences
against FBE (paired.png), and the record's paired differences over several worlds (`lfg eval-table --plot`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.lines
import matplotlib.pyplot as plt
import numpy as np

from lab.eval.results import EvalReportError
from lab.eval.stats import Interval
from lab.eval.summary import WorldFigures, record_order, world_figures
from lab.methods import PAPER_HM3D

_PAIRED_STYLE = {"gain": ("tab:green", "gain beyond its interval"), "loss": ("tab:red", "loss beyond its interval"),
                 "neither": ("tab:gray", "interval includes 0")}
_WORLD_MARKERS = ("o", "s", "^", "D")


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


def plot_paired(summary: dict[str, dict], paired: dict[str, Interval], paired_spl: dict[str, Interval],
                out_png: Path, *, title: str = "") -> Path:
    """The paired differences against FBE with their intervals, the figures that answer the benchmark's
    question: a method helps only where its whole interval lies right of the zero line."""
    methods = [m for m in paired if m in paired_spl]
    return _plot_paired_worlds({"": (summary, paired, paired_spl)}, methods, out_png, title)


def plot_worlds(worlds: dict[str, Sequence[dict]], out_png: Path, *, title: str = "") -> Path:
    """The record table's paired Δ success and Δ SPL against FBE, one marker shape per world: the record's
    answer to whether a scorer helps, at a glance."""
    per_world = world_figures(worlds)
    methods = record_order(m for _, paired, _ in per_world.values() for m in paired)
    return _plot_paired_worlds(per_world, methods, out_png, title)


def _plot_paired_worlds(per_world: dict[str, WorldFigures], methods: Sequence[str], out_png: Path,
                        title: str) -> Path:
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
