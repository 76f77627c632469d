"""The methods of the benchmark's comparison (paper section 6, tables 1 and 2): how the planner uses
scores, and which scorer makes them; the settings that make a stack run one."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config import LlmVariant, MappingSettings, PlannerPolicy, SimSettings

SCORES_WAIT_MARGIN_S = 10.0  # beyond a planner's scores wait, before the sim resends the frame
LOCKSTEP_DETECTIONS_WAIT_S = 30.0  # at most, with a scores wait: how long mapping waits for a frame's detections



@dataclass(frozen=True)
class Method:
    """A method of the paper's comparison: how the planner uses scores, and which scorer makes them."""

    name: str
    policy: PlannerPolicy
    variant: LlmVariant | None  # None: no scorer runs
    local_embedding: bool = False  # the planner also scores clusters itself with the embedding model

    def env(self) -> dict[str, str]:
        """The settings that make a stack run this method."""
        env = {"LFG_PLANNER_POLICY": self.policy}
        if self.variant:
            env["LFG_LLM_VARIANT"] = self.variant
        if self.local_embedding:
            env["LFG_PLANNER_LOCAL_EMBEDDING"] = "true"
        return env


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("fbe", "fbe", None),
    Method("lfg", "lfg", "lfg"),
    Method("greedy", "greedy", "greedy"),
    Method("only-positive", "lfg", "only-positive"),
    Method("no-cot", "lfg", "no-cot"),
    Method("ask", "lfg", "ask"),
    Method("random", "lfg", "random"),
    # a control: greedy's planner on scores that know nothing, so that what greedy's results (success, SPL,
    # score AUC) owe to its planner can be told from what they owe to its model
    Method("greedy-random", "greedy", "random"),
    Method("logprobs", "lfg", "logprobs"),
    Method("embedding", "lfg", "embedding"),
    Method("lfg-rotated", "lfg", "lfg-rotated"),
    # embedding scores on the robot at once; the LLM's polled scores replace them when they come
    Method("hybrid", "lfg", "lfg", local_embedding=True),
)}

# eval-only methods: their scores come from the ground truth and are published by the benchmark itself
ORACLE = "oracle"
ORACLES = (ORACLE, "oracle-positive")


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
PAPER_HM3D: dict[str, dict[str, float]] = {
    "fbe": {"success": 61.1, "spl": 34.0},
    "greedy": {"success": 54.4, "spl": 26.9},
    "lfg": {"success": 68.9, "spl": 36.0},
    "no-cot": {"success": 62.3},
    "only-positive": {"success": 64.2},
    "random": {"success": 61.1},
    "logprobs": {"success": 60.4},
    "ask": {"success": 62.4},
}

TABLE1_METHODS: tuple[str, ...] = ("fbe", "greedy", "lfg", "embedding", "hybrid", "oracle", "oracle-positive")
ABLATION_METHODS: tuple[str, ...] = ("only-positive", "no-cot", "ask", "random", "logprobs")
