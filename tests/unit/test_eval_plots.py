"""The figures of the eval reports (lab/eval/plots.py): summary.png, paired.png and the record plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lab.eval.plots import _method_labels, plot_paired, plot_summary, plot_worlds
from lab.eval.results import EvalReportError
from lab.eval.stats import paired_differences
from lab.eval.summary import summarise
from tests.unit.eval_rows import PNG_MAGIC, mixed_rows, png_size

# ------------------------------------------------------------------------------------------------- plots


def test_plot_summary_writes_a_png(tmp_path):
    summary = summarise(mixed_rows())
    out = plot_summary(summary, tmp_path / "nested" / "plots" / "summary.png", title="run")
    assert out == tmp_path / "nested" / "plots" / "summary.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert out.stat().st_size > 1000


def test_plot_summary_refuses_an_empty_summary(tmp_path):
    with pytest.raises(ValueError):
        plot_summary({}, tmp_path / "x.png")


def _green_pixels(path: Path) -> int:
    import cv2

    image = cv2.imread(str(path))  # BGR; matplotlib's tab:green is (44, 160, 44) in RGB
    return int(np.all(np.abs(image.astype(int) - (44, 160, 44)) <= 10, axis=2).sum())


def test_plots_grow_in_height_not_width_as_methods_are_added(tmp_path):
    rows = mixed_rows()
    few = summarise([r for r in rows if r["method"] in ("fbe", "lfg")])
    many = summarise(rows)
    few_size = png_size(plot_summary(few, tmp_path / "few.png"))
    many_size = png_size(plot_summary(many, tmp_path / "many.png"))
    assert many_size[0] == few_size[0]
    assert many_size[1] > few_size[1]


def test_plot_paired_draws_the_differences_and_refuses_none(tmp_path):
    rows = mixed_rows()
    summary = summarise(rows)
    paired = paired_differences(rows, metric="success")
    paired_spl = paired_differences(rows, metric="spl")
    assert paired_spl["lfg"].low > 0  # a gain beyond its interval, drawn green
    out = plot_paired(summary, paired, paired_spl, tmp_path / "paired.png", title="run")
    width, height = png_size(out)
    assert width > 1000 and height > 300
    even = [dict(r, success=r["method"] == "fbe" or r["success"], spl=0.5) for r in rows
            if r["method"] in ("fbe", "lfg")]  # lfg as good as FBE: no interval excludes 0
    even_out = plot_paired(summarise(even), paired_differences(even, metric="success"),
                           paired_differences(even, metric="spl"), tmp_path / "even.png")
    assert _green_pixels(out) > _green_pixels(even_out) + 100  # both have the legend's green marker
    with pytest.raises(EvalReportError):
        plot_paired(summary, {}, {}, tmp_path / "none.png")


def test_plot_labels_mark_methods_with_fewer_episodes():
    assert _method_labels(["fbe", "lfg@6m"], [[100, 100], [67, 100]]) == ["fbe", "lfg@6m (67 + 100 ep.)"]
    assert _method_labels(["fbe", "lfg"], [[10], [10]]) == ["fbe", "lfg"]  # full methods keep bare names


def test_plot_worlds_shares_its_rows_among_worlds_and_refuses_what_it_cannot_draw(tmp_path):
    rows = mixed_rows()
    gibson = [dict(r, world="gibson") for r in rows if r["method"] in ("fbe", "lfg")]
    one = png_size(plot_worlds({"generated": rows}, tmp_path / "one.png"))
    two = png_size(plot_worlds({"generated": rows, "Gibson": gibson}, tmp_path / "two.png"))
    assert two == one  # a world adds markers to the methods' rows, not panels or rows
    with pytest.raises(EvalReportError, match="no paired"):
        plot_worlds({"generated": [r for r in rows if r["method"] == "fbe"]}, tmp_path / "none.png")
    with pytest.raises(EvalReportError, match="worlds fit"):
        plot_worlds({f"w{i}": rows for i in range(5)}, tmp_path / "five.png")
