"""What one planning step is decided on: the mapping service's messages of one frame.

The mapping service publishes a grid, frontiers, clusters and, when its frontiers say so, a goal
sighting per frame, each as its own message; they may come in any order. A step is complete once
the first three are in and the sighting is there or not announced. It is decided then (or, in
lockstep, once its cluster set is scored), or with what it has when its waits run out.
"""

from __future__ import annotations

from dataclasses import dataclass

from shared.messages import Clusters, Frontiers, GoalSighting, MapGrid, TimeoutKind

STEP_MESSAGES = ("grid", "clusters", "frontiers", "goal")  # the StepInputs attribute of each map message


@dataclass
class StepInputs:
    """The map messages of one frame gathered so far, and when the step started waiting for them.

    first_arrival_s: when its first message came; map_complete_s: when its last map message came (the
    scores wait starts there), None while incomplete. Times are on the caller's monotonic clock.
    """

    first_arrival_s: float
    grid: MapGrid | None = None
    clusters: Clusters | None = None
    frontiers: Frontiers | None = None
    goal: GoalSighting | None = None
    map_complete_s: float | None = None

    def map_complete(self) -> bool:
        if self.grid is None or self.clusters is None or self.frontiers is None:
            return False
        return self.goal is not None or not self.frontiers.goal_sighted

    def receive(self, attribute: str, message: MapGrid | Clusters | Frontiers | GoalSighting, now_s: float) -> None:
        """Keep one map message (attribute: one of STEP_MESSAGES); the step is complete from the first
        message that completes it."""
        if attribute not in STEP_MESSAGES:
            raise ValueError(f"a step holds {STEP_MESSAGES}, not {attribute!r}")
        setattr(self, attribute, message)
        if self.map_complete_s is None and self.map_complete():
            self.map_complete_s = now_s

    def overdue(self, now_s: float, scores_wait_s: float, inputs_wait_s: float) -> TimeoutKind | None:
        """The input this step stops waiting for at now_s: "scores" (complete, its scores wait over),
        "inputs" (incomplete after inputs_wait_s, but with the grid and frontiers a decision needs), or
        None: it waits on."""
        if self.map_complete_s is not None:
            return "scores" if now_s - self.map_complete_s > scores_wait_s else None
        if now_s - self.first_arrival_s > inputs_wait_s and self.grid is not None and self.frontiers is not None:
            return "inputs"
        return None

    def given_up(self, timed_out: TimeoutKind | None) -> list[TimeoutKind]:
        """The inputs this step is decided without: the one it timed out on, then the detections its grid
        was mapped without."""
        kinds: list[TimeoutKind] = [timed_out] if timed_out else []
        if self.grid is not None and self.grid.without_detections:
            kinds.append("detections")
        return kinds
