"""The markdown of `lfg eval`'s reports: summary.md (the paper's tables 1 and 2 and a threshold sweep), the
record table over several worlds, and putting that table between the markers of docs/evaluation.md."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from lab.eval.results import EvalReportError
from lab.eval.stats import Interval
from lab.eval.summary import WorldFigures, is_threshold_sweep, record_order, world_figures
from lab.methods import ABLATION_METHODS, PAPER_HM3D, TABLE1_METHODS

_MISSING = "—"
TABLE_START = "<!-- record table: lfg eval-table, do not edit by hand -->"
TABLE_END = "<!-- end of record table -->"

_INTRO = ("Figures are means with 95% intervals: Wilson for success, Student t for the others. "
          "The paper's figures are HM3D ObjectNav (another simulator and scene set), for reference only.")
_GLOSSARY = ("cached sets/ep: cluster sets per episode answered from the LLM cache that all episodes share "
             "(no request sent). turn-backs/ep: how often the planner left a frontier target it had not reached "
             "for one behind the robot (the frontier was cleared from afar, or the heuristic changed its mind; "
             "older results do not count them, and where only some episodes do, their number is in brackets). "
             "score AUC: the chance that the planner ranks a cluster in a goal's room or within 3 m of a goal "
             "(the oracle's truth) above one that is not, over every cluster scored (0.5: the scores know "
             "nothing, 1: the oracle), with a bootstrap interval over houses; within episodes: the same over pairs "
             "of clusters of one episode only (the planner never compares clusters of different episodes).")
_HYBRID_NOTE = ("hybrid runs as on the robot: steps never wait for the LLM. The planner's embedding scores "
                "count from the first step and the LLM's replace them when they come, so its episodes depend "
                "on how fast the model answers and do not repeat exactly.")
_DELTA_NOTE = ("Δ: difference over the episodes both methods ran (same house, episode and seed), in "
               "percentage points: in success rate with Newcombe's 95% interval for paired proportions, in SPL "
               "with a Student t interval on the per-episode differences; * marks an interval that excludes 0.")

# the Δ columns of summary.md: each header with the paired differences it shows
DeltaColumns = list[tuple[str, dict[str, Interval]]]


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    """The lines of a markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def markdown_summary(summary: dict[str, dict], *, title: str, paired: dict[str, Interval] | None = None,
                     world: str = "", paired_spl: dict[str, Interval] | None = None) -> str:
    """The paper's tables 1 and 2 (plus a threshold sweep) for our runs, with the paper's HM3D figures beside."""
    lines = [f"# {title}", ""]
    if world:
        lines += [f"World: {world}", ""]
    if not summary:
        return "\n".join(lines + ["No episodes.", ""])
    lines += [_INTRO, ""]
    deltas = [(header, table) for header, table in (("Δ success vs FBE", paired), ("Δ SPL vs FBE", paired_spl))
              if table is not None]
    for section in (_methods_section, _ablations_section, _sweep_section):
        lines += section(summary, deltas)
    return "\n".join(lines + _notes(summary, deltas))


def _methods_section(summary: dict[str, dict], deltas: DeltaColumns) -> list[str]:
    methods = [m for m in TABLE1_METHODS if m in summary]
    if not methods:
        return []
    return ["## Methods", "", *markdown_table(
        ["Method", "Episodes", "Success (%)", "SPL (%)", "Soft SPL (%)", "DTG (m)", "LLM req/ep", "tokens/ep",
         "cached sets/ep", "turn-backs/ep", "score AUC", "within episodes", "Paper HM3D success / SPL",
         *(header for header, _ in deltas)],
        [[m, str(s["episodes"]), _percent(s["success"]), _percent(s["spl"]), _percent(s["soft_spl"]),
          _metres(s["dtg_m"]), f"{s['llm_requests_per_episode']:.1f}", _tokens(s),
          _cached(s), _turn_backs_text(s), _auc_text(s), _auc_text(s, "score_auc_within"),
          _paper(m, "success", "spl"), *_delta_cells(m, deltas)]
         for m in methods for s in [summary[m]]]), ""]


def _ablations_section(summary: dict[str, dict], deltas: DeltaColumns) -> list[str]:
    """lfg beside its ablations, and every method outside the paper's tables (but not a sweep's)."""
    others = [m for m in summary if m not in TABLE1_METHODS and m not in ABLATION_METHODS and not is_threshold_sweep(m)]
    methods = [m for m in ("lfg", *ABLATION_METHODS) if m in summary] + others
    if not [m for m in methods if m != "lfg"]:
        return []
    return ["## Ablations", "", *markdown_table(
        ["Method", "Episodes", "Success (%)", "SPL (%)", "LLM req/ep", "tokens/ep", "cached sets/ep",
         "turn-backs/ep", "score AUC", "within episodes", "Paper HM3D success (%)",
         *(header for header, _ in deltas)],
        [[m, str(s["episodes"]), _percent(s["success"]), _percent(s["spl"]),
          f"{s['llm_requests_per_episode']:.1f}", _tokens(s), _cached(s),
          _turn_backs_text(s), _auc_text(s), _auc_text(s, "score_auc_within"), _paper(m, "success"),
          *_delta_cells(m, deltas)]
         for m in methods for s in [summary[m]]]), ""]


def _sweep_section(summary: dict[str, dict], deltas: DeltaColumns) -> list[str]:
    """The NAME@Xm methods, grouped by NAME in order of appearance and sorted by threshold within."""
    sweep = [m for m in summary if is_threshold_sweep(m)]
    if not sweep:
        return []
    order = list({m.split("@", 1)[0]: None for m in sweep})
    sweep.sort(key=lambda m: (order.index(m.split("@", 1)[0]), summary[m].get("cluster_threshold_m") or math.inf))
    return ["## Cluster threshold sweep", "", *markdown_table(
        ["Method", "Threshold (m)", "Episodes", "Success (%)", "SPL (%)", "Soft SPL (%)", "DTG (m)",
         "LLM req/ep", "score AUC", "within episodes", *(header for header, _ in deltas)],
        [[m, _threshold_text(s.get("cluster_threshold_m")), str(s["episodes"]), _percent(s["success"]),
          _percent(s["spl"]), _percent(s["soft_spl"]), _metres(s["dtg_m"]),
          f"{s['llm_requests_per_episode']:.1f}", _auc_text(s), _auc_text(s, "score_auc_within"),
          *_delta_cells(m, deltas)]
         for m in sweep for s in [summary[m]]]), ""]


def _notes(summary: dict[str, dict], deltas: DeltaColumns) -> list[str]:
    """The paragraphs under the tables: what the columns mean, and what the rows warn of."""
    lines = [_GLOSSARY, ""]
    if "hybrid" in summary or any(m.startswith("hybrid@") for m in summary):
        lines += [_HYBRID_NOTE, ""]
    timed_out = _timed_out_text(summary)
    if timed_out:
        lines += [timed_out, ""]
    versions = {m: summary[m].get("code_versions", {}) for m in summary}
    if any(set(v) - {"unrecorded"} for v in versions.values()):
        lines += ["Code versions (episodes): " + "; ".join(
            f"{m} " + ", ".join(f"{version} ({n})" for version, n in v.items()) for m, v in versions.items()), ""]
    if deltas:
        lines += [_DELTA_NOTE, ""]
    return lines


def worlds_table(worlds: dict[str, Sequence[dict]]) -> str:
    """One line per method over several worlds (the record table): success with its interval,
    SPL, the paired Δ against FBE with their intervals (* where 0 is outside) and the score AUC, per world."""
    per_world = world_figures(worlds)
    methods = record_order(m for summary, _, _ in per_world.values() for m in summary)
    header = ["method", "episodes"]
    for name in worlds:
        header += [f"{name}: success", "SPL", "Δ success", "Δ SPL", "score AUC"]
    lines = []
    for m in methods:
        counts = [str(summary[m]["episodes"]) if m in summary else "0" for summary, _, _ in per_world.values()]
        lines.append([m, " + ".join(counts), *(cell for figures in per_world.values()
                                               for cell in _world_cells(m, figures))])
    timed_out = _timed_out_text({f"{m} ({name})": s for name, (summary, _, _) in per_world.items()
                                 for m, s in summary.items()})
    return "\n".join(markdown_table(header, lines) + (["", timed_out] if timed_out else [])) + "\n"


def _world_cells(method: str, figures: WorldFigures) -> list[str]:
    """A method's five cells of one world in the record table; empty where it has no episodes there."""
    summary, paired, paired_spl = figures
    if method not in summary:
        return [""] * 5
    s = summary[method]
    return [_percent(s["success"]), f"{100 * s['spl']['mean']:.1f}",
            *(_delta(method, table) if method != "fbe" else "" for table in (paired, paired_spl)),
            _auc_text(s) if s.get("score_auc") is not None else ""]


def embed_table(path: Path, table: str) -> None:
    """Put `table` between the record-table markers of a markdown file (docs/evaluation.md), so that the
    table people read is the one the committed rows give, rebuilt rather than typed."""
    text = path.read_text(encoding="utf-8")
    start, end = text.find(TABLE_START), text.find(TABLE_END)
    if start < 0 or end < start:
        raise EvalReportError("no_markers", f"{path} has no {TABLE_START} ... {TABLE_END} block to fill")
    body = text[:start] + TABLE_START + "\n" + table.rstrip("\n") + "\n" + text[end:]
    path.write_text(body, encoding="utf-8")


# ------------------------------------------------------------------------------------------------ cells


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


def _delta_cells(method: str, deltas: DeltaColumns) -> list[str]:
    return [_delta(method, table) for _, table in deltas]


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


def _tokens(s: dict) -> str:
    """Tokens an episode, with the prompt's share where the rows count it apart."""
    prompt = s.get("llm_prompt_tokens_per_episode")
    return f"{s['llm_tokens_per_episode']:.0f}" + (f" ({prompt:.0f} prompt)" if prompt is not None else "")
