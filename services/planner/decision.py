"""One planning step's decision: the paper's loop body ("Instantiating LFG") on the robot's map.

Goal mapped and close -> STOP; otherwise, in order: no way out of the robot's cell -> turn; forward
steps kept being blocked -> the heading escape (control.HeadingEscape); goal mapped -> follow the
geodesic path to its approach cell; else argmax h(f) over the frontiers (scoring.py) under the
policy (fbe, lfg: h(f); greedy: toward the cluster the model named) and follow the path to it;
nothing reachable -> look all around, then STOP. Paths are planned on the map inflated by the
robot's radius and a margin, else on a tight one (pathing.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.planner.control import REACHED_M, CollisionMonitor, GoalApproach, HeadingEscape
from services.planner.fields import FieldCache, Inflation, desired_yaw, follow, target_xy
from services.planner.memory import (
    SearchMemory,
    note_drawing_cluster,
    note_language_evidence,
    note_reached_target,
    unexhausted,
)
from services.planner.pathing import DistanceField
from services.planner.scorebook import ClusterScores
from services.planner.scoring import FrontierChoice, ScoringParams, choose_frontier, choose_frontier_toward_cluster
from services.planner.step import StepInputs
from shared.actions import Action
from shared.config import PlannerSettings
from shared.geometry import GridSpec, Pose2D
from shared.messages import FrontierH, Frontiers

UNREACHABLE_GOAL_GIVE_UP_STEPS = 25
ESCAPE_AFTER_STUCK_STEPS = 3
# With the goal in the map, one blocked step starts the escape: the patch it leaves can close the last metre
# to the goal and send the robot round the house, while a turn of 30 deg usually clears what blocked it.
GOAL_ESCAPE_AFTER_STUCK_STEPS = 1
MAX_FRONTIERS_LISTED = 1024  # frontiers whose h(f) a subgoal lists (what a Subgoal message holds)


@dataclass(frozen=True)
class DecisionParams:
    """The planner settings a decision reads (shared.config.PlannerSettings has their units and defaults)."""

    policy: str
    scoring: ScoringParams
    inflation: Inflation
    lookahead_m: float
    turn_threshold_deg: float
    target_reached_m: float
    full_turn_steps: int  # turns of turn_deg in a full turn on the spot
    trust_decay: float
    warmup_m: float  # robust: the trust grows from 0 with the path, whole after this many metres (0: at once)

    @classmethod
    def from_settings(cls, s: PlannerSettings) -> DecisionParams:
        scoring = ScoringParams(w_pos=s.w_pos, w_neg=s.w_neg, delta_m=s.delta_m, rule=s.rule,
                                robust_bonus_m=s.robust_bonus_m)
        return cls(s.policy, scoring,
                   Inflation(s.robot_radius_m, s.inflation_margin_m, s.path_clearance_weight, s.path_clearance_band_m),
                   s.lookahead_m, s.turn_threshold_deg, s.target_reached_m, int(np.ceil(360.0 / s.turn_deg)),
                   s.robust_trust_decay, s.robust_warmup_m)


@dataclass(frozen=True)
class Decision:
    """The action and the Subgoal message's fields, with what happened on the way for the shell to count:
    collision maps forgotten, a frontier chosen on the tight map, the escape's action, pathing errors."""

    action: Action
    subgoal: dict[str, Any]
    patches_forgotten: int = 0
    tight_plan: bool = False
    escape_action: Action | None = None
    pathing_errors: tuple[str, ...] = ()


def idle_subgoal(frontier_count: int) -> dict[str, Any]:
    """The Subgoal fields of a step without a target; the decisions that have one fill it in."""
    return {"mode": "done", "target_x_m": None, "target_y_m": None, "frontier_id": None, "h": None,
            "frontier_count": frontier_count}


def argmax_h(cells: list[np.ndarray], field: DistanceField, spec: GridSpec, scores: ClusterScores,
             params: ScoringParams) -> FrontierChoice | None:
    return choose_frontier(cells, field, spec, scores.centers, scores.pos, scores.neg, params)


def toward_named_cluster(cells: list[np.ndarray], field: DistanceField, spec: GridSpec, scores: ClusterScores,
                         params: ScoringParams) -> FrontierChoice | None:
    return choose_frontier_toward_cluster(cells, field, spec, scores.centers, scores.pos)


FRONTIER_CHOICE = {"fbe": argmax_h, "lfg": argmax_h, "greedy": toward_named_cluster}  # by PlannerSettings.policy


@dataclass
class Decider:
    """Decides steps with the robot's controllers, which keep state across the steps of an episode."""

    params: DecisionParams
    collisions: CollisionMonitor
    approach: GoalApproach
    escape: HeadingEscape

    @classmethod
    def from_settings(cls, s: PlannerSettings) -> Decider:
        return cls(DecisionParams.from_settings(s),
                   CollisionMonitor(min_progress_m=s.collision_min_progress_m, robot_radius_m=s.robot_radius_m),
                   GoalApproach(stop_distance_m=s.stop_distance_m), HeadingEscape(turn_deg=s.turn_deg))

    def decide(self, inputs: StepInputs, pose: Pose2D, full_spec: GridSpec, memory: SearchMemory,
               scores: ClusterScores) -> Decision:
        """The step's action and subgoal; updates memory (outcome, targets given up, turns on the spot)."""
        idle = idle_subgoal(len(inputs.frontiers.frontiers))
        memory.note_pose(pose)
        if len(memory.goal_points) and self.approach.should_stop(pose, memory.goal_points):
            memory.outcome = "stopped_at_goal"  # whatever the map around the robot looks like
            return Decision(Action.STOP, {**idle, "mode": "goal"})
        fields = FieldCache(inputs.grid, full_spec, pose, memory.collision_cells, self.params.inflation)
        decision = self._recover(fields, memory, idle)
        if decision is None:
            decision = self._approach_goal(fields, memory, idle)
        if decision is None:
            decision = self._explore(inputs.frontiers, fields, full_spec, memory, scores, idle)
        return dataclasses.replace(decision, patches_forgotten=fields.patches_forgotten,
                                   pathing_errors=tuple(fields.errors))

    def _recover(self, fields: FieldCache, memory: SearchMemory, idle: dict[str, Any]) -> Decision | None:
        """Turn where no field reaches out of the robot's cell; escape where forward steps kept being blocked."""
        if fields.none_open() and memory.collision_cells:
            fields.forget_patches()  # the patches of blocked steps all around the robot cover its own cell
        if fields.none_open():
            return Decision(Action.TURN_LEFT, {**idle, "mode": "recover"})
        goal_known = bool(len(memory.goal_points))
        if self.collisions.stuck_steps < (GOAL_ESCAPE_AFTER_STUCK_STEPS if goal_known else ESCAPE_AFTER_STUCK_STEPS):
            return None
        # blocked again and again: try the other headings of this spot, nearest to the way ahead first
        yaw = desired_yaw(memory.last_target, fields.get, fields.spec, fields.pose, self.params.lookahead_m,
                          straight=goal_known)
        action = self.escape.action(fields.pose, yaw)
        if action is not None:
            return Decision(action, {**idle, "mode": "recover"}, escape_action=action)
        self.collisions.reset()  # wedged: every heading is blocked here
        self.escape.reset()
        return Decision(Action.TURN_LEFT, {**idle, "mode": "recover"})

    def _approach_goal(self, fields: FieldCache, memory: SearchMemory, idle: dict[str, Any]) -> Decision | None:
        """Head for the goal's approach cell while one is reachable; None once given up or not mapped."""
        if not len(memory.goal_points) or memory.unreachable_goal_steps >= UNREACHABLE_GOAL_GIVE_UP_STEPS:
            return None
        pose, spec = fields.pose, fields.spec
        for tight in (False, True):
            field = fields.get(tight)
            target = self.approach.approach_target(field, spec, memory.goal_points) if field is not None else None
            if target is None:
                continue
            where = target_xy(spec, target)
            if math.hypot(where["target_x_m"] - pose.x_m, where["target_y_m"] - pose.y_m) <= REACHED_M:
                # On the approach cell (chosen so that stopping there is close enough), a few cm
                # off its centre: the controller has no heading left and would turn on the spot.
                memory.outcome = "stopped_at_goal"
                return Decision(Action.STOP, {**idle, "mode": "goal", **where})
            action = follow(field, spec, pose, target, self.params.lookahead_m, self.params.turn_threshold_deg)
            return Decision(action, {**idle, "mode": "goal", **where})
        memory.unreachable_goal_steps += 1
        return None

    def _explore(self, frontiers: Frontiers, fields: FieldCache, full_spec: GridSpec, memory: SearchMemory,
                 scores: ClusterScores, idle: dict[str, Any]) -> Decision:
        """argmax over the frontiers under the policy; look all around, then STOP, when none is reachable."""
        note_reached_target(memory, fields.pose, self.params.target_reached_m, self.params.full_turn_steps)
        if memory.drawing_clusters:
            note_language_evidence(memory, _frontier_xy(frontiers, full_spec), self.params.scoring.delta_m)
        choice, field, tight = self._choose_frontier(frontiers, fields, full_spec, memory, scores)
        if choice is None and memory.collision_cells:
            # Collision patches can wall the robot into a pocket; forget them before giving up. The target
            # it was driving at is given up with them: the way there is what it kept bumping into, and
            # choosing it again would repeat the bumps, the patches and this reset for the rest of the episode.
            fields.forget_patches()
            if memory.last_explore_target is not None:
                memory.exhausted_targets.append(memory.last_explore_target)
                memory.last_explore_target = None
            choice, field, tight = self._choose_frontier(frontiers, fields, full_spec, memory, scores)
        if choice is None and memory.scan_turns < self.params.full_turn_steps:
            # Nothing reachable in view (the first frame may face a wall): look all around first.
            memory.scan_turns += 1
            return Decision(Action.TURN_LEFT, {**idle, "mode": "recover"})
        if choice is None:
            if len(memory.goal_points):
                memory.outcome = "stopped_unreachable"
            return Decision(Action.STOP, idle)
        memory.scan_turns = 0
        note_drawing_cluster(memory, choice, scores.centers)
        frontier = frontiers.frontiers[choice.index]
        subgoal = {**idle, "mode": "explore", "frontier_id": frontier.id, "h": float(choice.h[choice.index]),
                   "frontier_h": [FrontierH(id=f.id, h=float(h)) for f, h in zip(frontiers.frontiers, choice.h)
                                  if np.isfinite(h)][:MAX_FRONTIERS_LISTED],
                   **target_xy(fields.spec, choice.target_cell)}
        action = follow(field, fields.spec, fields.pose, choice.target_cell, self.params.lookahead_m,
                        self.params.turn_threshold_deg)
        return Decision(action, subgoal, tight_plan=tight)

    def _choose_frontier(self, frontiers: Frontiers, fields: FieldCache, full_spec: GridSpec, memory: SearchMemory,
                         scores: ClusterScores) -> tuple[FrontierChoice | None, DistanceField | None, bool]:
        """(choice, the field it was made on, whether that is the tight one); (None, None, False) if none."""
        origin = np.array(fields.origin, dtype=np.int64)
        cells = [unexhausted(f.cells, full_spec, memory.exhausted_targets, self.params.target_reached_m) - origin
                 for f in frontiers.frontiers]
        choose = FRONTIER_CHOICE[self.params.policy]
        scoring = dataclasses.replace(self.params.scoring, agreement=scores.agreement,
                                      trust=memory.language_trust(self.params.trust_decay, self.params.warmup_m))
        for tight in (False, True):
            field = fields.get(tight)
            found = choose(cells, field, fields.spec, scores, scoring) if field is not None else None
            if found is not None:
                return found, field, tight
        return None, None, False


def _frontier_xy(frontiers: Frontiers, spec: GridSpec) -> np.ndarray:
    """Every frontier cell's centre [M, 2] in metres."""
    cells = [np.asarray(f.cells).reshape(-1, 2) for f in frontiers.frontiers]
    if not cells:
        return np.empty((0, 2))
    rows_cols = np.concatenate(cells, axis=0)
    x, y = spec.cell_to_world(rows_cols[:, 0], rows_cols[:, 1])
    return np.stack([x, y], axis=1)
