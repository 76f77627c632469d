"""What `lfg eval` runs: the methods (with a cluster threshold), the episodes in a stable order, and the
results log that a rerun resumes from."""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

from lab.methods import METHODS, ORACLE, ORACLE_METHODS, ORACLES, method
from lab.stack import REPO_ROOT, ROBOT_SERVICES, services_for
from services.planner.scoring import RULES
from services.sim.worlds import (
    WorldKind,
    WorldRequestError,
    world_kind,
)
from shared.config import PlannerSettings

log = logging.getLogger(__name__)

# NAME, NAME@Xm (its cluster threshold), oracle@aucA (truth mixed with noise to score AUC A), oracle@aucA@Xm,
# each with +RULE (the planner rule it runs under)
_LABEL = re.compile(r"^(?P<name>[a-z-]+)(@auc(?P<auc>[0-9]*\.?[0-9]+))?(@(?P<metres>[0-9]+(\.[0-9]+)?)m)?"
                    r"(\+(?P<rule>[a-z]+))?$")
DEFAULT_RULE = PlannerSettings.model_fields["rule"].default


@functools.lru_cache(maxsize=1)
def code_version() -> str | None:
    """The commit episodes run on, "+changes" when the code differs from it: results that pile up over
    weeks must show which code made them. None outside a git checkout (an installed image)."""
    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=10)

    try:
        head = git("rev-parse", "--short=12", "HEAD")
        if head.returncode != 0:
            return None
        # the code only: appending to a committed results.jsonl must not mark the next rows as changed code
        changed = git("status", "--porcelain", "--", "services", "shared", "lab", "pyproject.toml").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() + ("+changes" if changed else "")


class EvalError(ValueError):
    """Arguments that cannot make an evaluation (unknown method, no houses)."""


@dataclass(frozen=True)
class EvalMethod:
    """A method of the comparison, possibly at its own cluster threshold ("lfg@3m")."""

    label: str
    name: str
    cluster_threshold_m: float | None
    target_auc: float | None = None  # an oracle's: None for the truth itself
    rule: str | None = None  # the planner rule; None: the planner's setting

    @property
    def scored(self) -> bool:
        """Whether cluster scores go over the bus (an LLM, embedding or random scorer, or the oracle)."""
        return self.name in ORACLES or method(self.name).variant is not None

    @property
    def services(self) -> tuple[str, ...]:
        return ROBOT_SERVICES if self.name in ORACLES else services_for(self.name)

    def env(self) -> dict[str, str]:
        chosen = None if self.name in ORACLES else method(self.name)
        env = chosen.env() if chosen else {"LFG_PLANNER_POLICY": "lfg"}
        if chosen and chosen.local_embedding:
            # hybrid is measured as it runs on the robot: it acts on its embedding scores and never waits for the LLM
            env["LFG_PLANNER_SCORES_WAIT_S"] = "0"
        if self.cluster_threshold_m is not None:
            env["LFG_MAPPING_CLUSTER_THRESHOLD_M"] = str(self.cluster_threshold_m)
        if self.rule is not None:
            env["LFG_PLANNER_RULE"] = self.rule
        return env


def parse_methods(spec: str, cluster_threshold_m: float | None = None, rule: str | None = None) -> list[EvalMethod]:
    """The methods of a comma-separated list; `rule` is the planner rule of those that use scores and have no
    +RULE of their own, named in their labels unless it is the default one (FBE is the same under any)."""
    methods = [_parse_method(label, cluster_threshold_m) for label in (p.strip() for p in spec.split(",")) if label]
    if rule is not None:
        methods = [_under_rule(m, rule) for m in methods]
    if not methods:
        raise EvalError("no methods given")
    return methods


def _under_rule(m: EvalMethod, rule: str) -> EvalMethod:
    if m.rule is not None or not m.scored:
        return m
    if rule not in RULES:
        raise EvalError(f"no planner rule {rule!r}; known: {', '.join(RULES)}")
    label = m.label if rule == DEFAULT_RULE else f"{m.label}+{rule}"
    return dataclasses.replace(m, label=label, rule=rule)


def _parse_method(label: str, cluster_threshold_m: float | None) -> EvalMethod:
    match = _LABEL.match(label)
    name = match["name"] if match else label
    if name not in ORACLES and name not in METHODS:
        raise EvalError(f"unknown method {name!r}; known: {', '.join([*METHODS, *ORACLES])}")
    threshold = float(match["metres"]) if match["metres"] else cluster_threshold_m
    target_auc = ORACLE_METHODS[name].target_auc if name in ORACLES else None
    if match["auc"]:
        if name != ORACLE:
            raise EvalError(f"{label!r}: only the oracle takes a score AUC (oracle@auc0.7)")
        target_auc = float(match["auc"])
        if not 0.0 < target_auc < 1.0:
            raise EvalError(f"{label!r}: a noisy oracle's score AUC lies strictly between 0 and 1")
    if match["rule"] and match["rule"] not in RULES:
        raise EvalError(f"{label!r}: no planner rule {match['rule']!r}; known: {', '.join(RULES)}")
    return EvalMethod(label, name, threshold, target_auc, match["rule"])


@dataclass(frozen=True)
class EpisodeJob:
    """One episode of the evaluation, identified independently of the method that runs it."""

    world: str
    house: str | None  # Gibson scene name or house file path; None for generated houses
    seed: int
    episode_index: int

    @property
    def key(self) -> str:
        return f"{self.world}|{Path(self.house).name if self.house else ''}|{self.seed}|{self.episode_index}"


def episode_jobs(world: str, episodes: int, seed: int, houses_dir: Path | None) -> list[EpisodeJob]:
    """The first `episodes` episodes in a stable order spread over the houses (round-robin)."""
    kind = _world_kind(world)
    if kind.houses is None:
        return [EpisodeJob(world, None, seed + i, 0) for i in range(episodes)]
    if houses_dir is None or not houses_dir.is_dir():
        raise EvalError(f"--world {world} needs --houses DIR (got {houses_dir})")
    houses = kind.houses(houses_dir)
    if not houses:
        raise EvalError(f"no {kind.house_files} files in {houses_dir}")
    return [EpisodeJob(world, houses[i % len(houses)], seed, i // len(houses)) for i in range(episodes)]


def _world_kind(world: str) -> WorldKind:
    try:
        return world_kind(world)
    except WorldRequestError as exc:
        raise EvalError(str(exc)) from None


class ResultsLog:
    """OUT/results.jsonl: one line per finished episode, flushed at once; what is there is done."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.done: set[tuple[str, str]] = set()
        self.rows: list[dict[str, Any]] = []
        if path.is_file():
            text = path.read_text()
            if text and not text.endswith("\n"):
                # a crash in the middle of a write: drop the torn line, that episode runs again
                log.warning("dropping a torn last line of results", extra={"path": str(path)})
                text = text[:text.rfind("\n") + 1]
                path.write_text(text)
            for number, line in enumerate(text.splitlines(), start=1):
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:
                    log.warning("skipping a torn line of results", extra={"line": number})
                    continue
                self.rows.append(row)
                self.done.add((row["method"], row["job"]))

    def append(self, row: dict[str, Any]) -> None:
        with self.path.open("a") as out:
            out.write(json.dumps(row) + "\n")
            out.flush()
        self.rows.append(row)
        self.done.add((row["method"], row["job"]))


def pending_turns(methods: list[EvalMethod], jobs: list[EpisodeJob], results: ResultsLog, turn: int | None = None
                  ) -> Iterator[tuple[EvalMethod, list[EpisodeJob]]]:
    """What is left to run, method after method; with a turn, every method's next `turn` episodes in turn,
    so that in a run of days the last method has as many episodes as the first when it stops."""
    size = turn or len(jobs) or 1
    for start in range(0, len(jobs), size):
        for m in methods:
            pending = [job for job in jobs[start:start + size] if (m.label, job.key) not in results.done]
            if pending:
                yield m, pending
