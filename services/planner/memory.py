"""What the search remembers between the steps of an episode, and the rules that update it.

Collision patches (cells of the full grid where forward steps were blocked), the goal's points once
mapped, frontier targets given up on, the turns on the spot, the targets of the last subgoals, and the
evidence on the language scores: the clusters whose scores drew the robot away from the nearest frontier,
and how many of them it saw all around without finding the goal (the robust rule's trust).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.planner.scoring import FrontierChoice, turns_back
from shared.geometry import GridSpec, Pose2D

DRAWN_MARGIN_M = 0.01  # a choice this much farther than the nearest frontier was the scores' doing
SAME_CLUSTER_M = 0.5  # centres closer than this are one cluster (centres move a little as clusters grow)


@dataclass(kw_only=True)
class SearchMemory:
    """outcome: "running" until a decision ends the episode ("stopped_at_goal", "stopped_unreachable",
    "stopped_nothing_left"); last_explore_target survives the recovery turns in between; last_target, of
    the last explore or goal subgoal, is where an escape heads; turn_backs counts unreached targets left
    for one behind the robot (scoring.turns_back)."""

    collision_cells: set[tuple[int, int]] = field(default_factory=set)
    goal_points: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    unreachable_goal_steps: int = 0
    outcome: str = "running"
    exhausted_targets: list[tuple[float, float]] = field(default_factory=list)
    near_target_steps: int = 0
    scan_turns: int = 0
    last_subgoal: dict[str, Any] = field(default_factory=dict)
    last_explore_target: tuple[float, float] | None = None
    last_target: tuple[float, float] | None = None
    turn_backs: int = 0
    drawing_clusters: list[tuple[float, float]] = field(default_factory=list)  # centres, not yet seen all around
    language_misses: int = 0
    travelled_m: float = 0.0  # the path so far, from the poses of the steps decided
    last_xy: tuple[float, float] | None = None

    def note_pose(self, pose: Pose2D) -> None:
        if self.last_xy is not None:
            self.travelled_m += float(np.hypot(pose.x_m - self.last_xy[0], pose.y_m - self.last_xy[1]))
        self.last_xy = (pose.x_m, pose.y_m)

    def language_trust(self, decay: float, warmup_m: float = 0.0) -> float:
        """In [0, 1]: decay ** (clusters that drew the robot, were seen all around, and did not hold the goal),
        scaled by the path so far over warmup_m while that is shorter: scores steer nothing at the start, where a
        goal near the robot is found soonest by looking nearest first."""
        warmup = 1.0 if warmup_m <= 0.0 else min(1.0, self.travelled_m / warmup_m)
        return warmup * decay ** self.language_misses

    def note_subgoal(self, pose: Pose2D, subgoal: dict[str, Any], reached_m: float) -> bool:
        """Remember the step's subgoal; True when it leaves an unreached explore target for one behind the
        robot (counted in turn_backs)."""
        turned_back = False
        if subgoal["target_x_m"] is not None:
            self.last_target = (subgoal["target_x_m"], subgoal["target_y_m"])
        if subgoal["mode"] == "explore":
            target = (subgoal["target_x_m"], subgoal["target_y_m"])
            if self.last_explore_target is not None and turns_back(
                    pose.x_m, pose.y_m, self.last_explore_target, target, reached_m):
                self.turn_backs += 1
                turned_back = True
            self.last_explore_target = target
        self.last_subgoal = subgoal
        return turned_back


def note_reached_target(memory: SearchMemory, pose: Pose2D, reached_m: float, full_turn_steps: int) -> None:
    """A frontier target the robot stands at but which is still a frontier cannot be cleared by
    looking (a cell hidden under a wall's edge, say): exclude it, or FBE shuttles between two."""
    target = memory.last_subgoal
    near = target.get("mode") == "explore" and target.get("target_x_m") is not None and \
        np.hypot(target["target_x_m"] - pose.x_m, target["target_y_m"] - pose.y_m) <= reached_m
    memory.near_target_steps = memory.near_target_steps + 1 if near else 0
    # a full turn on the spot has not cleared it: looking cannot clear it
    if memory.near_target_steps >= full_turn_steps:
        memory.exhausted_targets.append((target["target_x_m"], target["target_y_m"]))
        memory.near_target_steps = 0


def unexhausted(cells: np.ndarray, spec: GridSpec, exhausted_targets: list[tuple[float, float]],
                reached_m: float) -> np.ndarray:
    """The frontier cells [N, 2] of spec (int64) farther than reached_m from every target given up on."""
    if not exhausted_targets:
        return cells.astype(np.int64)
    xs, ys = spec.cell_to_world(cells[:, 0], cells[:, 1])
    targets = np.asarray(exhausted_targets)
    gap2 = (xs[:, None] - targets[None, :, 0]) ** 2 + (ys[:, None] - targets[None, :, 1]) ** 2
    keep = gap2.min(axis=1) > reached_m ** 2
    return cells[keep].astype(np.int64)


def note_drawing_cluster(memory: SearchMemory, choice: FrontierChoice, centers_xy: np.ndarray) -> None:
    """Remember the cluster whose scores made the choice a frontier other than the nearest."""
    if choice.cluster_index < 0 or choice.dist_m <= float(np.min(choice.frontier_dist_m)) + DRAWN_MARGIN_M:
        return
    x, y = (float(v) for v in centers_xy[choice.cluster_index])
    if all(np.hypot(x - cx, y - cy) > SAME_CLUSTER_M for cx, cy in memory.drawing_clusters):
        memory.drawing_clusters.append((x, y))


def note_language_evidence(memory: SearchMemory, frontier_xy: np.ndarray, reach_m: float) -> None:
    """A drawing cluster with no frontier cell (frontier_xy [M, 2], metres) left within reach_m, its surroundings
    all seen, and the goal still not in the map, is a miss."""
    if len(memory.goal_points) or not memory.drawing_clusters:
        return
    frontier_xy = np.asarray(frontier_xy, dtype=np.float64).reshape(-1, 2)

    def open_around(c: tuple[float, float]) -> bool:
        return bool(len(frontier_xy)) and float(np.min(np.hypot(frontier_xy[:, 0] - c[0],
                                                                   frontier_xy[:, 1] - c[1]))) <= reach_m

    kept = [c for c in memory.drawing_clusters if open_around(c)]
    memory.language_misses += len(memory.drawing_clusters) - len(kept)
    memory.drawing_clusters = kept
