"""The curve of `lfg eval-curve` (lab/eval/curve.py, lab/eval/curve_plot.py): paired Δ against FBE placed at each
scorer's AUC, per world and planner rule."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lab.cli import main
from lab.eval.curve import (
    break_even,
    curve_json,
    curve_markdown,
    curve_points,
    curve_table,
    known_auc,
    load_measured_auc,
    monotone,
    on_line,
    rule_lines,
    split_rule,
    sure_gain,
)
from lab.eval.curve_plot import plot_curve
from lab.eval.results import EvalReportError
from lab.eval.stats import Interval, paired_differences
from tests.unit.eval_rows import make_row

EPISODES = 12


def _method_rows(method: str, wins: int, spl: float, *, world: str = "procedural", episodes: int = EPISODES,
                 first: int = 0) -> list[dict]:
    """`episodes` episodes in 4 houses: the first `wins` succeed with SPL `spl`, the rest fail."""
    return [make_row(method, f"h{i % 4}", i, i < wins, spl=spl if i < wins else 0.0, world=world)
            for i in range(first, first + episodes)]


def _curve_rows() -> list[dict]:
    """FBE (6 of 12, SPL 0.4) and scorers whose gains grow with their AUC under the paper rule, flat under robust."""
    rows = _method_rows("fbe", 6, 0.4)
    for method, wins, spl in (("anti-oracle", 4, 0.3), ("random", 6, 0.38), ("oracle@auc0.7", 8, 0.45),
                              ("oracle", 11, 0.6), ("embedding", 6, 0.4), ("random+robust", 7, 0.42),
                              ("oracle+robust", 7, 0.42), ("oracle@auc0.7+robust", 7, 0.44)):
        rows += _method_rows(method, wins, spl)
    return rows


def _by_method(points):
    return {p.method: p for p in points}


# ------------------------------------------------------------------------------------------------ labels


def test_labels_give_the_rule_and_the_known_scorers_their_auc():
    assert split_rule("random+robust") == ("random", "robust")
    assert split_rule("oracle@auc0.7@2m+paper") == ("oracle@auc0.7@2m", "paper")
    assert split_rule("embedding") == ("embedding", "paper")  # rows do not record the rule: the default one
    assert split_rule("my-scorer+odd") == ("my-scorer+odd", "paper")  # not a rule: part of the name
    assert known_auc("random") == 0.5 and known_auc("oracle") == 1.0 and known_auc("anti-oracle") == 0.2
    assert known_auc("oracle@auc0.65") == 0.65 and known_auc("oracle@auc0.9@6m") == 0.9
    assert known_auc("greedy-random") == 0.5 and known_auc("random@2m") == 0.5
    assert known_auc("embedding") is None and known_auc("random-s1") is None and known_auc("fbe") is None
    # the line: the truth's kind of scores at the default threshold; the others are points beside it
    assert all(on_line(s) for s in ("random", "oracle", "anti-oracle", "oracle@auc0.7"))
    assert not any(on_line(s) for s in ("oracle@2m", "random@6m", "oracle-positive", "greedy-random", "embedding"))


def test_the_auc_file_takes_score_auc_lines_and_refuses_others(tmp_path):
    path = tmp_path / "auc.jsonl"
    path.write_text(
        json.dumps({"method": "embedding", "world": "procedural", "sets": 80,
                    "score_auc": {"mean": 0.6, "low": 0.58, "high": 0.62}, "score_auc_within": None}) + "\n\n"
        + json.dumps({"method": "hybrid", "pooled": 0.55}) + "\n"
        + json.dumps({"method": "mute", "world": "procedural", "score_auc": None}) + "\n")
    measured = load_measured_auc([path])
    assert measured == {("procedural", "embedding"): Interval(0.6, 0.58, 0.62), (None, "hybrid"): Interval(0.55, 0.55,
                                                                                                          0.55)}
    (tmp_path / "bad.jsonl").write_text("not json\n")
    with pytest.raises(EvalReportError, match="line 1"):
        load_measured_auc([tmp_path / "bad.jsonl"])


# ------------------------------------------------------------------------------------------------ points


def test_points_carry_the_paired_differences_against_fbe_at_their_auc():
    rows = _curve_rows()
    measured = {("procedural", "embedding"): Interval(0.6, 0.58, 0.62)}
    points = _by_method(curve_points(rows, measured))
    assert set(points) == {m for m in {r["method"] for r in rows} if m != "fbe"}
    success, spl = paired_differences(rows, metric="success"), paired_differences(rows, metric="spl")
    for method, p in points.items():
        assert p.pairs == EPISODES and p.success == success[method] and p.spl == spl[method]
    assert points["oracle"].success.mean == pytest.approx(5 / 12)
    assert points["oracle"].spl.mean == pytest.approx((11 * 0.6 - 6 * 0.4) / 12)
    assert points["anti-oracle"].spl.mean == pytest.approx((4 * 0.3 - 6 * 0.4) / 12)
    assert {m: p.auc.mean for m, p in points.items()} == {
        "anti-oracle": 0.2, "random": 0.5, "oracle@auc0.7": 0.7, "oracle": 1.0, "embedding": 0.6,
        "random+robust": 0.5, "oracle+robust": 1.0, "oracle@auc0.7+robust": 0.7}
    assert points["embedding"].auc == Interval(0.6, 0.58, 0.62) and not points["embedding"].on_line
    assert {m: p.rule for m, p in points.items() if p.rule != "paper"} == {
        "random+robust": "robust", "oracle+robust": "robust", "oracle@auc0.7+robust": "robust"}
    assert points["oracle+robust"].scorer == "oracle"
    # a line's points in AUC order, the paper rule's first, the points beside the lines after
    assert [p.method for p in curve_points(rows, measured)] == [
        "anti-oracle", "random", "oracle@auc0.7", "oracle", "embedding",
        "random+robust", "oracle@auc0.7+robust", "oracle+robust"]


def test_fbe_is_every_rules_baseline_and_each_world_pairs_apart():
    rows = _curve_rows() + [dict(r, method="fbe+robust", spl=0.1) for r in _method_rows("fbe", 6, 0.4)[:2]]
    rows += _method_rows("fbe", 3, 0.2, world="gibson") + _method_rows("oracle", 6, 0.5, world="gibson")
    points = curve_points(rows)
    gibson = [p for p in points if p.world == "gibson"]
    assert [(p.method, p.pairs) for p in gibson] == [("oracle", EPISODES)]
    assert gibson[0].success.mean == pytest.approx(3 / 12)
    # FBE under a +RULE is FBE: its later rows replace the earlier ones of the same episodes
    robust = _by_method(p for p in points if p.world == "procedural")["oracle+robust"]
    assert robust.pairs == EPISODES and robust.spl.mean == pytest.approx((7 * 0.42 - 4 * 0.4 - 2 * 0.1) / 12)
    assert [p.world for p in points][0] == "procedural"  # worlds in the order of the rows


def test_a_method_without_fbe_pairs_is_reported_not_drawn_and_none_at_all_is_an_error(tmp_path):
    rows = _curve_rows() + _method_rows("oracle@auc0.9", 12, 0.7, first=100)  # episodes FBE never ran
    rows += _method_rows("hybrid", 6, 0.4)[:1]
    points = _by_method(curve_points(rows))
    lonely, single = points["oracle@auc0.9"], points["hybrid"]
    assert (lonely.pairs, lonely.success, lonely.spl) == (0, None, None)
    assert "0 episodes shared with FBE" in lonely.note and "1 episode shared with FBE" in single.note
    assert "no AUC" in points["embedding"].note and points["random"].note == ""
    markdown = curve_markdown(list(points.values()), rule_lines(list(points.values())), title="t")
    assert "| procedural | paper | oracle@auc0.9 | 0.90 | 0 | — | — |" in markdown
    assert "oracle@auc0.9 (procedural): 0 episodes shared with FBE" in markdown
    # the line is drawn through the points that have pairs only
    assert next(line for line in rule_lines(list(points.values()))
                if line.rule == "paper" and line.metric == "spl").points == 4
    with pytest.raises(EvalReportError, match="no method shares 2 episodes"):
        curve_points(_method_rows("fbe", 6, 0.4) + _method_rows("random", 6, 0.4, first=50))


def test_shared_only_keeps_the_episodes_every_method_ran():
    rows = _curve_rows() + _method_rows("oracle@auc0.9", 8, 0.5, episodes=8)
    everything, shared = _by_method(curve_points(rows)), _by_method(curve_points(rows, shared_only=True))
    assert everything["random"].pairs == EPISODES and shared["random"].pairs == 8
    assert all(p.pairs == 8 for p in shared.values())


# ------------------------------------------------------------------------------------------------- lines


def _line(*points: tuple[float, float, float, float]) -> list[tuple[float, Interval]]:
    return [(auc, Interval(mean, low, high)) for auc, mean, low, high in points]


def test_the_line_helpers_say_whether_it_rises_and_from_where_it_pays():
    rising = _line((0.2, -0.05, -0.1, 0.0), (0.5, -0.01, -0.05, 0.03), (0.7, 0.03, -0.01, 0.07),
                   (1.0, 0.12, 0.05, 0.2))
    assert monotone(rising) is True
    assert break_even(rising) == pytest.approx(0.5 + 0.01 / 0.04 * 0.2)  # between 0.5 and 0.7
    assert sure_gain(rising) == 1.0
    dipping = _line((0.2, 0.02, 0.01, 0.03), (0.5, 0.05, 0.01, 0.08), (1.0, 0.03, 0.01, 0.06))
    assert monotone(dipping) is False and break_even(dipping) == 0.2 and sure_gain(dipping) == 0.2
    falling = _line((0.2, 0.05, 0.0, 0.1), (1.0, -0.02, -0.04, 0.0))
    assert break_even(falling) is None and sure_gain(falling) is None
    assert monotone(falling[:1]) is None and break_even([]) is None


def test_rule_lines_per_world_and_rule_in_the_table_and_json():
    points = curve_points(_curve_rows(), {("procedural", "embedding"): Interval(0.6, 0.58, 0.62)})
    lines = {(line.rule, line.metric): line for line in rule_lines(points)}
    assert set(lines) == {("paper", "success"), ("paper", "spl"), ("robust", "success"), ("robust", "spl")}
    paper, robust = lines["paper", "spl"], lines["robust", "spl"]
    assert (paper.points, paper.lowest_auc, paper.monotone) == (4, 0.2, True)
    assert 0.5 < paper.break_even_auc < 0.7  # random loses a little, the noisy oracle at 0.7 gains
    assert (robust.points, robust.monotone, robust.break_even_auc) == (3, False, 0.5)
    markdown = curve_markdown(points, rule_lines(points), title="Curve")
    assert "procedural, paper rule (4 points): never falls as the AUC rises; breaks even at AUC 0.5" in markdown
    assert "| world | rule | method | AUC | n pairs | Δ success [95% CI] | Δ SPL [95% CI] |" in markdown
    assert "| procedural | robust | random+robust | 0.50 | 12 | +8.3 [" in curve_table(points)
    assert "| procedural | paper | embedding | 0.60 [0.58, 0.62] | 12 | +0.0 [" in curve_table(points)
    data = json.loads(json.dumps(curve_json(points, rule_lines(points))))
    assert data["baseline"] == "fbe" and len(data["points"]) == len(points) and len(data["lines"]) == 4
    assert data["points"][0]["auc"] == {"mean": 0.2, "low": 0.2, "high": 0.2}


# ------------------------------------------------------------------------------------------------- plot


def _ink(path) -> tuple[np.ndarray, int]:
    from matplotlib.image import imread

    image = imread(str(path))[..., :3]  # RGB floats in [0, 1]
    return image, int(np.any(image < 0.9, axis=2).sum())


def test_the_plot_is_a_real_image_with_a_panel_per_metric_and_world(tmp_path):
    rows = _curve_rows() + _method_rows("fbe", 3, 0.2, world="gibson") + _method_rows("oracle", 6, 0.5,
                                                                                       world="gibson")
    points = curve_points(rows, {(None, "embedding"): Interval(0.6, 0.58, 0.62)})
    one = plot_curve([p for p in points if p.world == "procedural"], tmp_path / "one.png", title="curve")
    two = plot_curve(points, tmp_path / "nested" / "two.png")
    image, ink = _ink(one)
    assert image.shape[0] > 500 and image.shape[1] > 500 and ink > 5000
    blue = np.all(np.abs(image - np.array([31, 119, 180]) / 255) < 0.05, axis=2).sum()  # tab:blue, the paper rule
    orange = np.all(np.abs(image - np.array([255, 127, 14]) / 255) < 0.05, axis=2).sum()  # tab:orange, robust
    assert blue > 100 and orange > 100
    assert _ink(two)[0].shape[1] > image.shape[1] * 1.5  # a column per world
    unplaced = _by_method(curve_points(_curve_rows()))["embedding"]  # no AUC given
    with pytest.raises(EvalReportError, match="no method"):
        plot_curve([unplaced], tmp_path / "none.png")


def test_the_command_writes_the_table_the_plot_and_the_json(tmp_path, capsys):
    results = tmp_path / "run"
    results.mkdir()
    (results / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in _curve_rows()))
    auc = tmp_path / "auc.jsonl"
    auc.write_text(json.dumps({"method": "embedding", "world": "procedural",
                               "score_auc": {"mean": 0.6, "low": 0.58, "high": 0.62}}) + "\n")
    out = tmp_path / "curve"
    assert main(["eval-curve", "--results", str(results), "--auc", str(auc), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("| world | rule | method |") and "| procedural | paper | embedding | 0.60" in printed
    assert printed in (out / "curve.md").read_text()
    assert _ink(out / "curve.png")[1] > 5000
    assert {p["method"] for p in json.loads((out / "curve.json").read_text())["points"]} >= {"oracle", "embedding"}
    with pytest.raises(SystemExit, match="lfg eval-curve: missing"):
        main(["eval-curve", "--results", str(tmp_path / "nowhere"), "--out", str(out)])


# -------------------------------------------------------------------------------------------- end to end


@pytest.mark.integration
def test_eval_then_curve_end_to_end(tmp_path):
    from lab.eval.jobs import episode_jobs, parse_methods
    from lab.eval.run import run_eval

    # short episodes on threads of one process: what is checked is that eval's rows make a curve
    jobs = episode_jobs("procedural", 2, seed=3, houses_dir=None)
    run_eval(parse_methods("fbe,random,oracle"), jobs, tmp_path / "run", scores_wait_s=30, max_steps=40,
             topology="inproc", plot_episodes=0)
    assert main(["eval-curve", "--results", str(tmp_path / "run"), "--out", str(tmp_path / "curve")]) == 0
    data = json.loads((tmp_path / "curve" / "curve.json").read_text())
    assert {(p["method"], p["auc"]["mean"], p["pairs"]) for p in data["points"]} == {("random", 0.5, 2),
                                                                                    ("oracle", 1.0, 2)}
    assert _ink(tmp_path / "curve" / "curve.png")[1] > 5000
