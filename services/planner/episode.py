"""One episode as the planner keeps it: the search's memory, its score book, and its step counts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.planner.control import CollisionMonitor, HeadingEscape
from services.planner.memory import SearchMemory
from services.planner.scorebook import ScoreBook
from shared.actions import Action
from shared.geometry import GridSpec, Pose2D
from shared.messages import GoalSighting, Scores, TimeoutKind


@dataclass
class EpisodePlan(SearchMemory, ScoreBook):
    """decided: frame ids decided (their late inputs are stale); timed_out_steps: steps decided without an
    input that was waited for, timed_out_by: those steps per input given up on (EpisodeStatus).

    The fields of both bases are keyword-only, so the episode id stays the one positional argument."""

    episode_id: str
    goal: str | None = None
    steps: int = 0
    path_length_m: float = 0.0
    last_pose: Pose2D | None = None
    last_action: Action | None = None
    decided: set[int] = field(default_factory=set)
    timed_out_steps: int = 0
    timed_out_by: dict[TimeoutKind, int] = field(default_factory=dict)

    def count_given_up(self, kinds: list[TimeoutKind]) -> None:
        """A step decided without these inputs."""
        if kinds:
            self.timed_out_steps += 1
            for kind in kinds:
                self.timed_out_by[kind] = self.timed_out_by.get(kind, 0) + 1

    def arrive(self, pose: Pose2D, full_spec: GridSpec, goal: GoalSighting | None, collisions: CollisionMonitor,
               escape: HeadingEscape) -> None:
        """A new step: the path walked since the last one, whether its action was blocked, the goal's points."""
        if self.last_pose is not None:
            self.path_length_m += self.last_pose.distance_to(pose)
            # a forward step that moved too little leaves a collision patch ahead of the robot (it has no
            # bump sensor) and a heading the escape does not try again at this spot
            for row, col in collisions.observe(self.last_pose, self.last_action, pose, full_spec):
                self.collision_cells.add((int(row), int(col)))
            if collisions.last_blocked:
                escape.note_blocked(pose)
        if goal is not None:
            self.goal_points = np.asarray(goal.points_xy, dtype=np.float64)

    def end_step(self, pose: Pose2D, action: Action) -> None:
        """The step is decided: the robot acts from pose; a STOP no decision explained ends the search."""
        self.last_pose, self.last_action = pose, action
        self.steps += 1
        if action == Action.STOP and self.outcome == "running":
            self.outcome = "stopped_nothing_left"

    def trace(self, pose: Pose2D, action: Action, subgoal: dict[str, Any]) -> dict[str, Any]:
        """One decided step for the debug log."""
        return {"step": self.steps, "action": action.name, "mode": subgoal["mode"], "x_m": round(pose.x_m, 3),
                "y_m": round(pose.y_m, 3), "yaw_deg": round(float(np.degrees(pose.yaw_rad)), 1),
                "target_x_m": subgoal["target_x_m"], "target_y_m": subgoal["target_y_m"],
                "goal_points": len(self.goal_points), "frontiers": subgoal["frontier_count"],
                "exhausted_targets": len(self.exhausted_targets), "collision_cells": len(self.collision_cells)}

    def status(self) -> dict[str, Any]:
        """The EpisodeStatus message's fields, but for episode and frame ids."""
        return {"steps": self.steps, "path_length_m": self.path_length_m, "outcome": self.outcome,
                "llm_requests": self.llm_requests, "llm_tokens": self.llm_tokens, "turn_backs": self.turn_backs,
                "language_misses": self.language_misses,
                "timed_out_steps": self.timed_out_steps, "timed_out_by": self.timed_out_by}


def scores_use(message: Scores, plan: EpisodePlan | None, finished: set[str]) -> str:
    """What a scores message is for: "stale" (a finished episode's, or another goal's than the running
    one), "early" (ahead of its episode's first map message), or "used" by the running episode."""
    if message.episode_id in finished or (plan is not None and message.episode_id == plan.episode_id
                                          and plan.goal is not None and message.goal_category != plan.goal):
        return "stale"
    if plan is None or message.episode_id != plan.episode_id:
        return "early"
    return "used"
