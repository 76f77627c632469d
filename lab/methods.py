"""The methods of the benchmark's comparison (paper section 6, tables 1 and 2): how the planner uses
scores, and which scorer makes them; the settings that make a stack run one."""

from __future__ import annotations

from dataclasses import dataclass, field

from services.llm.scorers import SCORERS, ReportTable, ScorerRow, scorer_row
from shared.config import MappingSettings, PlannerPolicy, SimSettings

SCORES_WAIT_MARGIN_S = 10.0  # beyond a planner's scores wait, before the sim resends the frame
LOCKSTEP_DETECTIONS_WAIT_S = 30.0  # at most, with a scores wait: how long mapping waits for a frame's detections


@dataclass(frozen=True)
class Method:
    """A method of the paper's comparison: how the planner uses scores, and which scorer makes them."""

    name: str
    policy: PlannerPolicy
    variant: str | None  # a row of the scorer table; None: no scorer runs
    local_embedding: bool = False  # the planner also scores clusters itself with the embedding model
    table: ReportTable = "other"  # where the reports list it: the paper's table 1 ("main"), table 2, or after
    paper_hm3d: dict[str, float] = field(default_factory=dict)  # the paper's HM3D success/SPL (%)

    def __post_init__(self) -> None:
        if self.variant is not None:
            scorer_row(self.variant)

    def env(self) -> dict[str, str]:
        """The settings that make a stack run this method."""
        env = {"LFG_PLANNER_POLICY": self.policy}
        if self.variant:
            env["LFG_LLM_VARIANT"] = self.variant
        if self.local_embedding:
            env["LFG_PLANNER_LOCAL_EMBEDDING"] = "true"
        return env


def _scorer_method(name: str, row: ScorerRow) -> Method:
    return Method(name, row.policy, name, table=row.table, paper_hm3d=row.paper_hm3d)


# FBE, one method per scorer of the table (same name), and the compositions that use a scorer another way
METHODS: dict[str, Method] = {m.name: m for m in (
    Method("fbe", "fbe", None, table="main", paper_hm3d={"success": 61.1, "spl": 34.0}),
    *(_scorer_method(name, row) for name, row in SCORERS.items()),
    # a control: greedy's planner on scores that know nothing, so that what greedy's results (success, SPL,
    # score AUC) owe to its planner can be told from what they owe to its model
    Method("greedy-random", "greedy", "random"),
    # embedding scores on the robot at once; the LLM's polled scores replace them when they come
    Method("hybrid", "lfg", "lfg", local_embedding=True, table="main"),
)}

# eval-only methods: their scores come from the ground truth and are published by the benchmark itself
@dataclass(frozen=True)
class OracleMethod:
    negatives: bool  # neg = 1 - pos; else neg = 0, which never steers the robot away from a place
    target_auc: float | None = None  # None: the truth itself; else truth and noise mixed to this score AUC


ORACLE = "oracle"
ORACLE_METHODS: dict[str, OracleMethod] = {
    ORACLE: OracleMethod(negatives=True),
    "oracle-positive": OracleMethod(negatives=False),
    "anti-oracle": OracleMethod(negatives=True, target_auc=0.2),  # confidently wrong: the adversarial case
}
ORACLES = tuple(ORACLE_METHODS)


def scores_wait_env(wait_s: float) -> dict[str, str]:
    """A lockstep scores wait, with a sim that neither resends a frame nor gives its episode up while the
    planner is waiting for the scores it needs (SmolLM2 takes about 50 s for an lfg set), and a mapping
    that waits for a frame's detections longer than usual, so that a perception slowed down by a loaded
    machine does not change the map and with it the episode."""
    env = {"LFG_PLANNER_SCORES_WAIT_S": str(wait_s)}
    if wait_s > 0:
        detections_wait_s = max(MappingSettings.model_fields["detections_wait_s"].default,
                                min(LOCKSTEP_DETECTIONS_WAIT_S, wait_s))
        default = SimSettings.model_fields["action_timeout_s"].default
        env["LFG_MAPPING_DETECTIONS_WAIT_S"] = str(detections_wait_s)
        env["LFG_SIM_ACTION_TIMEOUT_S"] = str(max(default, wait_s + detections_wait_s + SCORES_WAIT_MARGIN_S))
    return env


def method(name: str) -> Method:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}") from None


# The paper's HM3D ObjectNav results (percent). A different simulator and scene set from ours, so they are
# reference columns only, never compared statistically.
PAPER_HM3D: dict[str, dict[str, float]] = {name: m.paper_hm3d for name, m in METHODS.items() if m.paper_hm3d}
# the reports' tables: the paper's table 1 (with the oracles) and its ablations (table 2)
TABLE1_METHODS: tuple[str, ...] = (*(name for name, m in METHODS.items() if m.table == "main"), *ORACLES)
ABLATION_METHODS: tuple[str, ...] = tuple(name for name, m in METHODS.items() if m.table == "ablation")
