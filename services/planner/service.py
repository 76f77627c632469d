"""Planner shell: frontier-based exploration whose every choice is an argmax of h(f).

Each step it gathers the mapping service's messages of one frame (grid, clusters, frontiers and,
when flagged, the goal sighting), then: goal mapped -> go to it and STOP when close; else pick
the frontier maximising h(f) (paper, "Instantiating LFG") and follow a geodesic path to it;
nothing reachable left -> STOP. Language scores enter h(f) keyed by each cluster's content:
the llm service's (`plan.scores`) and, in hybrid mode, the planner's own embedding scores
(`plan.local_scores`, computed the moment a cluster set is new), which the llm service's replace
or are blended with. Clusters without scores count as unscored, so with no scorer this is FBE.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Callable
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from fastapi import APIRouter
from prometheus_client import Counter, Histogram

from services.planner.control import REACHED_M, CollisionMonitor, GoalApproach, HeadingEscape, next_action, path_bearing
from services.planner.pathing import DistanceField, PathingError, traversable_mask
from services.planner.scoring import ScoringParams, choose_frontier, choose_frontier_toward_cluster, turns_back
from shared.actions import Action
from shared.bus import EarlyInputs
from shared.config import PlannerSettings
from shared.embedding import EmbeddingScorer, checked_embedding_settings, load_embedding_scorer
from shared.geometry import UNKNOWN, GridSpec, Pose2D
from shared.keys import Stream
from shared.messages import (ActionCommand, Clusters, EpisodeStatus, Frontiers, GoalSighting, MapGrid, Scores,
                             Subgoal, Task, TimeoutKind)
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)

UNREACHABLE_GOAL_GIVE_UP_STEPS = 25
MAX_EMBEDDED_LABELS = 10  # per cluster, as the llm service shows them
SCORES_LISTED = 512  # by GET /scores
ESCAPE_AFTER_STUCK_STEPS = 3
# With the goal in the map, one blocked step starts the escape: the patch it leaves can close the last metre
# to the goal and send the robot round the house, while a turn of 30 deg usually clears what blocked it.
GOAL_ESCAPE_AFTER_STUCK_STEPS = 1
EARLY_SCORES_EPISODES = 4  # episodes whose scores are kept before their first map message


@dataclass
class _StepInputs:
    grid: MapGrid | None = None
    clusters: Clusters | None = None
    frontiers: Frontiers | None = None
    goal: GoalSighting | None = None
    first_arrival_s: float = field(default_factory=time.monotonic)
    map_complete_s: float | None = None  # when the last map message came; the scores wait starts here

    def map_complete(self) -> bool:
        if self.grid is None or self.clusters is None or self.frontiers is None:
            return False
        return self.goal is not None or not self.frontiers.goal_sighted


@dataclass
class EpisodePlan:
    episode_id: str
    goal: str | None = None
    steps: int = 0
    path_length_m: float = 0.0
    last_pose: Pose2D | None = None
    last_action: Action | None = None
    collision_cells: set[tuple[int, int]] = field(default_factory=set)
    goal_points: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    unreachable_goal_steps: int = 0
    outcome: str = "running"
    decided: set[int] = field(default_factory=set)
    exhausted_targets: list[tuple[float, float]] = field(default_factory=list)
    near_target_steps: int = 0
    scan_turns: int = 0
    last_subgoal: dict[str, Any] = field(default_factory=dict)
    last_explore_target: tuple[float, float] | None = None  # survives the recovery turns in between
    last_target: tuple[float, float] | None = None  # of the last explore or goal subgoal: where an escape heads
    turn_backs: int = 0  # unreached targets left for one behind the robot (scoring.turns_back)
    timed_out_steps: int = 0  # decided without an input that was waited for (EpisodeStatus.timed_out_steps)
    timed_out_by: dict[TimeoutKind, int] = field(default_factory=dict)  # steps per input given up on
    scores: dict[str, tuple[float, float]] = field(default_factory=dict)  # cluster key -> llm service's (pos, neg)
    local_scores: dict[str, tuple[float, float]] = field(default_factory=dict)  # cluster key -> on-robot embedding
    locally_scored_sets: set[str] = field(default_factory=set)
    answered_sets: set[str] = field(default_factory=set)  # Clusters.set_key() values the scorer answered
    llm_requests: int = 0
    llm_tokens: int = 0


def combined_scores(llm: tuple[float, float] | None, local: tuple[float, float] | None,
                    llm_weight: float) -> tuple[float, float] | None:
    """Hybrid: the llm service's scores where they exist (blended with the on-robot ones by llm_weight),
    else the on-robot embedding scores, else None (unscored)."""
    if llm is None or local is None:
        return llm if llm is not None else local
    return (llm_weight * llm[0] + (1 - llm_weight) * local[0], llm_weight * llm[1] + (1 - llm_weight) * local[1])


class PlannerService(ServiceShell):
    name = "planner"

    def __init__(self, settings: PlannerSettings) -> None:
        self.settings = settings
        self.params = ScoringParams(w_pos=settings.w_pos, w_neg=settings.w_neg, delta_m=settings.delta_m)
        self.collisions = CollisionMonitor(min_progress_m=settings.collision_min_progress_m,
                                           robot_radius_m=settings.robot_radius_m)
        self.approach = GoalApproach(stop_distance_m=settings.stop_distance_m)
        self.escape = HeadingEscape(turn_deg=settings.turn_deg)
        self.plan: EpisodePlan | None = None
        self.goals: dict[str, str] = {}
        self.finished: set[str] = set()
        # Scores can overtake the first map message of their episode (they come by another route, from
        # the llm service): kept until the episode's plan exists, or a lockstep step would wait for them
        # until its scores wait ran out.
        self.early_scores: EarlyInputs[Scores] = EarlyInputs(EARLY_SCORES_EPISODES)
        self.inputs: dict[int, _StepInputs] = {}
        self.uses_scores = settings.policy != "fbe"
        self.waits_for_scores = self.uses_scores and settings.scores_wait_s > 0
        self._full_turn_steps = int(np.ceil(360.0 / settings.turn_deg))
        self.decision_s: deque[float] = deque(maxlen=10_000)
        self.embedder: EmbeddingScorer | None = None
        self.embedding_settings = checked_embedding_settings() if settings.local_embedding and self.uses_scores \
            else None

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.decide_seconds = Histogram("lfg_planner_decision_seconds", "Time to choose one action",
                                        buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5),
                                        registry=ctx.registry)
        self.actions_total = Counter("lfg_planner_actions_total", "Actions sent", ["action"], registry=ctx.registry)
        self.incomplete = Counter("lfg_planner_incomplete_steps_total", "Steps decided without every input",
                                  registry=ctx.registry)
        self.collisions_forgotten = Counter("lfg_planner_collision_maps_cleared_total",
                                            "Collision patches dropped because they hid every frontier or "
                                            "covered the robot's own cell",
                                            registry=ctx.registry)
        self.stale = Counter("lfg_planner_stale_inputs_total", "Inputs of other episodes or decided frames",
                             registry=ctx.registry)
        self.scores_received = Counter("lfg_planner_scores_received_total", "Score messages by use",
                                       ["outcome"], registry=ctx.registry)
        self.tight_plans = Counter("lfg_planner_tight_plans_total",
                                   "Frontier choices made on the tight map (no safety margin) because the "
                                   "inflated one left no frontier reachable", registry=ctx.registry)
        self.escapes = Counter("lfg_planner_escape_actions_total",
                               "Actions of the heading escape: trying other headings where forward steps kept "
                               "being blocked", ["action"], registry=ctx.registry)
        self.turn_backs_total = Counter("lfg_planner_turn_backs_total",
                                        "Unreached frontier targets left for one behind the robot",
                                        registry=ctx.registry)
        self.scores_wait_timeouts = Counter("lfg_planner_scores_wait_timeouts_total",
                                            "Steps decided without the scores they waited for",
                                            registry=ctx.registry)
        if self.embedding_settings is not None:
            self.embedder = load_embedding_scorer(self.embedding_settings)
            self.local_sets = Counter("lfg_planner_local_embedding_sets_total", "Cluster sets scored on the robot",
                                      registry=ctx.registry)
            self.local_seconds = Histogram("lfg_planner_local_embedding_seconds", "Time to score one set on the robot",
                                           buckets=(0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1), registry=ctx.registry)
        router = APIRouter()
        router.add_api_route("/scores", self.scores_in_use, methods=["GET"])
        ctx.add_routes(router)
        for stream, handler in ((Stream.TASK, self.on_task), (Stream.MAP_GRID, self.on_grid),
                                (Stream.CLUSTERS, self.on_clusters), (Stream.FRONTIERS, self.on_frontiers),
                                (Stream.GOAL_SIGHTING, self.on_goal), (Stream.SCORES, self.on_scores)):
            ctx.subscribe(stream, handler)

    # ------------------------------------------------------------------ inputs

    def on_task(self, task: Task) -> None:
        self.goals[task.episode_id] = task.goal_category
        if self.plan and self.plan.episode_id == task.episode_id:
            self.plan.goal = task.goal_category

    def _slot(self, episode_id: str, frame_id: int) -> _StepInputs | None:
        if self.plan is None or self.plan.episode_id != episode_id:
            if episode_id in self.finished:
                self.stale.inc()
                return None
            if self.plan:
                self.finished.add(self.plan.episode_id)
            self.plan = EpisodePlan(episode_id, goal=self.goals.get(episode_id))
            self.inputs.clear()
            self.collisions.reset()
            self.escape.reset()
            for early in self.early_scores.take(episode_id):
                self._take_scores(early)
        if frame_id in self.plan.decided or self.plan.outcome != "running":
            self.stale.inc()
            return None
        return self.inputs.setdefault(frame_id, _StepInputs())

    def _receive(self, message: Any, attribute: str) -> None:
        slot = self._slot(message.episode_id, message.frame_id)
        if slot is None:
            return
        setattr(slot, attribute, message)
        if slot.map_complete_s is None and slot.map_complete():
            slot.map_complete_s = time.monotonic()
        if slot.map_complete_s is not None and self._scores_ready(slot):
            self._decide(message.frame_id)

    def _scores_ready(self, slot: _StepInputs) -> bool:
        """Lockstep with a scores wait (paper's synchronous use): a new cluster set waits for its scores."""
        clusters = slot.clusters
        if not self.waits_for_scores or clusters is None or not clusters.clusters or clusters.goal_category is None:
            return True
        return clusters.set_key() in self.plan.answered_sets

    def on_grid(self, message: MapGrid) -> None:
        self._receive(message, "grid")

    def on_clusters(self, message: Clusters) -> None:
        if self.embedder is not None:
            self._score_locally(message)
        self._receive(message, "clusters")

    def _score_locally(self, message: Clusters) -> None:
        """Hybrid: embedding scores for a new set at once, so the robot never lacks a heuristic."""
        if self._slot(message.episode_id, message.frame_id) is None or message.goal_category is None \
                or not message.clusters:
            return
        plan = self.plan
        set_key = message.set_key()
        if set_key in plan.locally_scored_sets:
            return
        labels = {c.key: sorted(set(c.labels))[:MAX_EMBEDDED_LABELS] for c in message.clusters}
        keys = sorted(labels)  # one entry per key, as the llm service asks: shared keys share scores
        result = self.embedder.score(message.goal_category, [labels[k] for k in keys])
        plan.local_scores.update({k: (p, n) for k, p, n in zip(keys, result.pos, result.neg)})
        plan.locally_scored_sets.add(set_key)
        self.local_sets.inc()
        self.local_seconds.observe(result.latency_s)

    def on_frontiers(self, message: Frontiers) -> None:
        self._receive(message, "frontiers")

    def on_goal(self, message: GoalSighting) -> None:
        self._receive(message, "goal")

    def on_scores(self, message: Scores) -> None:
        plan = self.plan
        if not self.uses_scores:
            self.scores_received.labels("ignored_fbe").inc()
            return
        if message.episode_id in self.finished or \
                (plan is not None and message.episode_id == plan.episode_id and plan.goal is not None
                 and message.goal_category != plan.goal):
            self.scores_received.labels("stale").inc()
            return
        if plan is None or message.episode_id != plan.episode_id:
            self.scores_received.labels("early").inc()
            self.early_scores.keep(message.episode_id, message)
            return
        self._take_scores(message)
        for frame_id in sorted(self.inputs):
            slot = self.inputs.get(frame_id)
            if slot is not None and slot.map_complete_s is not None and self._scores_ready(slot):
                self._decide(frame_id)

    def _take_scores(self, message: Scores) -> None:
        plan = self.plan
        self.scores_received.labels("used").inc()
        # keys of clusters that no longer exist are kept but never looked up: only current clusters are
        for score in message.scores:
            plan.scores[score.key] = (score.pos, score.neg)
        plan.answered_sets.add(message.set_key)
        plan.llm_requests += message.llm_requests
        plan.llm_tokens += message.llm_tokens

    def tick(self, now_s: float) -> None:
        """Decide a step whose inputs did not all arrive in time, with what it has."""
        for frame_id, slot in sorted(self.inputs.items()):
            if frame_id not in self.inputs:  # decided in this loop already
                continue
            if slot.map_complete_s is not None:
                if now_s - slot.map_complete_s > self.settings.scores_wait_s:
                    self.scores_wait_timeouts.inc()
                    self._decide(frame_id, timed_out="scores")
            elif now_s - slot.first_arrival_s > self.settings.inputs_wait_s and slot.grid is not None \
                    and slot.frontiers is not None:
                self.incomplete.inc()
                self._decide(frame_id, timed_out="inputs")

    # ------------------------------------------------------------------ decision

    def _decide(self, frame_id: int, timed_out: TimeoutKind | None = None) -> None:
        """`timed_out` names the input the step stopped waiting for ("scores" or "inputs")."""
        plan = self.plan
        slot = self.inputs.pop(frame_id)
        given_up = ([timed_out] if timed_out else []) + (["detections"] if slot.grid.without_detections else [])
        if given_up:
            plan.timed_out_steps += 1
            for kind in given_up:
                plan.timed_out_by[kind] = plan.timed_out_by.get(kind, 0) + 1
        # older frames can no longer be acted on: the robot has moved on
        for old in [f for f in self.inputs if f < frame_id]:
            del self.inputs[old]
        plan.decided.add(frame_id)
        started = time.perf_counter()
        grid = slot.grid
        pose = grid.pose.to_pose()
        full_spec = grid.grid.to_spec()
        if plan.last_pose is not None:
            plan.path_length_m += plan.last_pose.distance_to(pose)
            for row, col in self.collisions.observe(plan.last_pose, plan.last_action, pose, full_spec):
                plan.collision_cells.add((int(row), int(col)))
            if self.collisions.last_blocked:
                self.escape.note_blocked(pose)
        if slot.goal is not None:
            plan.goal_points = np.asarray(slot.goal.points_xy, dtype=np.float64)
        action, subgoal = self._choose(slot, pose, full_spec)
        if subgoal["target_x_m"] is not None:
            plan.last_target = (subgoal["target_x_m"], subgoal["target_y_m"])
        if subgoal["mode"] == "explore":
            target = (subgoal["target_x_m"], subgoal["target_y_m"])
            if plan.last_explore_target is not None and turns_back(
                    pose.x_m, pose.y_m, plan.last_explore_target, target, self.settings.target_reached_m):
                plan.turn_backs += 1
                self.turn_backs_total.inc()
            plan.last_explore_target = target
        elapsed = time.perf_counter() - started
        self.decide_seconds.observe(elapsed)
        self.decision_s.append(elapsed)
        plan.last_pose, plan.last_action = pose, action
        plan.steps += 1
        if log.isEnabledFor(logging.DEBUG):  # a line per step: for tracing an episode, off by default
            log.debug("decision", extra={"step": plan.steps, "action": action.name, "mode": subgoal["mode"],
                                         "x_m": round(pose.x_m, 3), "y_m": round(pose.y_m, 3),
                                         "yaw_deg": round(float(np.degrees(pose.yaw_rad)), 1),
                                         "target_x_m": subgoal["target_x_m"], "target_y_m": subgoal["target_y_m"],
                                         "goal_points": len(plan.goal_points),
                                         "frontiers": subgoal["frontier_count"],
                                         "exhausted_targets": len(plan.exhausted_targets),
                                         "collision_cells": len(plan.collision_cells)})
        if action == Action.STOP and plan.outcome == "running":
            plan.outcome = "stopped_nothing_left"
        if action == Action.STOP:
            self.inputs.clear()
        self.actions_total.labels(action.name).inc()
        publish = self.ctx.publish
        common = {"episode_id": plan.episode_id, "frame_id": frame_id}
        publish(Stream.ACTION, ActionCommand, action=action, **common)
        publish(Stream.SUBGOAL, Subgoal, **subgoal, **common)
        publish(Stream.STATUS, EpisodeStatus, steps=plan.steps, path_length_m=plan.path_length_m,
                outcome=plan.outcome, llm_requests=plan.llm_requests, llm_tokens=plan.llm_tokens,
                turn_backs=plan.turn_backs, timed_out_steps=plan.timed_out_steps,
                timed_out_by=plan.timed_out_by, **common)
        plan.last_subgoal = subgoal

    def _choose(self, slot: _StepInputs, pose: Pose2D, full_spec: GridSpec) -> tuple[Action, dict[str, Any]]:
        """The paper's loop body: goal in the map -> approach it; else argmax h(f) over frontiers."""
        plan = self.plan
        grid = slot.grid
        window = grid.occupancy
        r0, c0 = grid.window_row, grid.window_col
        spec = GridSpec(full_spec.origin_x_m + c0 * full_spec.cell_m, full_spec.origin_y_m + r0 * full_spec.cell_m,
                        full_spec.cell_m, window.shape[0], window.shape[1])
        frontier_count = len(slot.frontiers.frontiers)
        none = {"mode": "done", "target_x_m": None, "target_y_m": None, "frontier_id": None, "h": None,
                "frontier_count": frontier_count}
        if len(plan.goal_points) and self.approach.should_stop(pose, plan.goal_points):
            plan.outcome = "stopped_at_goal"  # whatever the map around the robot looks like
            return Action.STOP, {**none, "mode": "goal"}
        fields: dict[bool, DistanceField | None] = {}

        def field(tight: bool) -> DistanceField | None:
            if tight not in fields:
                fields[tight] = self._distance_field(window, spec, pose, (r0, c0), tight=tight)
            return fields[tight]

        def forget_patches() -> None:
            plan.collision_cells.clear()
            self.collisions_forgotten.inc()
            fields.clear()

        # The tight field (no safety margin) is the fallback for narrow doorways and for a robot that has
        # come closer to a wall than the margin allows, where the full inflation closes the way.
        if field(False) is None and field(True) is None and plan.collision_cells:
            forget_patches()  # the patches of blocked steps all around the robot cover its own cell
        if field(False) is None and field(True) is None:
            return Action.TURN_LEFT, {**none, "mode": "recover"}

        goal_known = bool(len(plan.goal_points))
        if self.collisions.stuck_steps >= (GOAL_ESCAPE_AFTER_STUCK_STEPS if goal_known else ESCAPE_AFTER_STUCK_STEPS):
            # blocked again and again: try the other headings of this spot, nearest to the way ahead first
            action = self.escape.action(pose, self._desired_yaw(field, spec, pose, straight=goal_known))
            if action is not None:
                self.escapes.labels(action.name).inc()
                return action, {**none, "mode": "recover"}
            self.collisions.reset()  # wedged: every heading is blocked here
            self.escape.reset()
            return Action.TURN_LEFT, {**none, "mode": "recover"}

        if len(plan.goal_points) and plan.unreachable_goal_steps < UNREACHABLE_GOAL_GIVE_UP_STEPS:
            for tight in (False, True):
                field_ = field(tight)
                target = self.approach.approach_target(field_, spec, plan.goal_points) if field_ else None
                if target is not None:
                    where = self._target_xy(spec, target)
                    if math.hypot(where["target_x_m"] - pose.x_m, where["target_y_m"] - pose.y_m) <= REACHED_M:
                        # On the approach cell (chosen so that stopping there is close enough), a few cm
                        # off its centre: the controller has no heading left and would turn on the spot.
                        plan.outcome = "stopped_at_goal"
                        return Action.STOP, {**none, "mode": "goal", **where}
                    return self._follow(field_, spec, pose, target), {**none, "mode": "goal", **where}
            plan.unreachable_goal_steps += 1

        centers, pos, neg = self._cluster_scores(slot.clusters)
        self._note_reached_target(pose)

        def choose() -> tuple[Any, DistanceField | None]:
            cells = [self._unexhausted(f.cells, full_spec) - np.array([r0, c0], dtype=np.int64)
                     for f in slot.frontiers.frontiers]
            for tight in (False, True):
                field_ = field(tight)
                found = self._choose_frontier(cells, field_, spec, centers, pos, neg) if field_ else None
                if found is not None:
                    if tight:
                        self.tight_plans.inc()
                    return found, field_
            return None, None

        choice, field_ = choose()
        if choice is None and plan.collision_cells:
            # Collision patches can wall the robot into a pocket; forget them before giving up. The target
            # it was driving at is given up with them: the way there is what it kept bumping into, and
            # choosing it again would repeat the bumps, the patches and this reset for the rest of the episode.
            forget_patches()
            if plan.last_explore_target is not None:
                plan.exhausted_targets.append(plan.last_explore_target)
                plan.last_explore_target = None
            choice, field_ = choose()
        if choice is None and plan.scan_turns < self._full_turn_steps:
            # Nothing reachable in view (the first frame may face a wall): look all around first.
            plan.scan_turns += 1
            return Action.TURN_LEFT, {**none, "mode": "recover"}
        if choice is None:
            if len(plan.goal_points):
                plan.outcome = "stopped_unreachable"
            return Action.STOP, none
        plan.scan_turns = 0
        frontier = slot.frontiers.frontiers[choice.index]
        return self._follow(field_, spec, pose, choice.target_cell), {
            **none, "mode": "explore", "frontier_id": frontier.id, "h": float(choice.h[choice.index]),
            **self._target_xy(spec, choice.target_cell)}

    def _choose_frontier(self, cells: list[np.ndarray], field_: DistanceField, spec: GridSpec, centers: np.ndarray,
                         pos: np.ndarray, neg: np.ndarray):
        if self.settings.policy == "greedy":
            return choose_frontier_toward_cluster(cells, field_, spec, centers, pos)
        return choose_frontier(cells, field_, spec, centers, pos, neg, self.params)

    def _distance_field(self, window: np.ndarray, spec: GridSpec, pose: Pose2D,
                        window_origin: tuple[int, int], *, tight: bool = False) -> DistanceField | None:
        """Geodesic distances from the robot over the inflated window, collision patches included.

        tight: inflate by the robot's radius less half a cell and no margin (a wall cell's centre lies up to
        half a cell behind the wall's face), so a gap the robot's body fits through stays open, to within a
        cell."""
        r0, c0 = window_origin
        extra = np.array([(r - r0, c - c0) for r, c in self.plan.collision_cells], dtype=np.int64).reshape(-1, 2)
        s = self.settings
        radius_m, margin_m = (s.robot_radius_m - spec.cell_m / 2, 0.0) if tight else \
            (s.robot_radius_m, s.inflation_margin_m)
        try:
            traversable = traversable_mask(window, extra, spec.cell_m, max(0.0, radius_m), margin_m)
            return DistanceField(traversable, spec, pose, known=window != UNKNOWN,
                                 clearance_weight=s.path_clearance_weight, clearance_band_m=s.path_clearance_band_m)
        except PathingError as exc:
            log.warning("no distance field", extra={"detail": str(exc)})
            return None

    def _note_reached_target(self, pose: Pose2D) -> None:
        """A frontier target the robot stands at but which is still a frontier cannot be cleared by
        looking (a cell hidden under a wall's edge, say): exclude it, or FBE shuttles between two."""
        plan = self.plan
        target = plan.last_subgoal
        near = target.get("mode") == "explore" and target.get("target_x_m") is not None and \
            np.hypot(target["target_x_m"] - pose.x_m, target["target_y_m"] - pose.y_m) <= self.settings.target_reached_m
        plan.near_target_steps = plan.near_target_steps + 1 if near else 0
        # a full turn on the spot has not cleared it: looking cannot clear it
        if plan.near_target_steps >= self._full_turn_steps:
            plan.exhausted_targets.append((target["target_x_m"], target["target_y_m"]))
            plan.near_target_steps = 0

    def _unexhausted(self, cells: np.ndarray, spec: GridSpec) -> np.ndarray:
        if not self.plan.exhausted_targets:
            return cells.astype(np.int64)
        xs, ys = spec.cell_to_world(cells[:, 0], cells[:, 1])
        targets = np.asarray(self.plan.exhausted_targets)
        gap2 = (xs[:, None] - targets[None, :, 0]) ** 2 + (ys[:, None] - targets[None, :, 1]) ** 2
        keep = gap2.min(axis=1) > self.settings.target_reached_m ** 2
        return cells[keep].astype(np.int64)

    def _cluster_scores(self, clusters: Clusters | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cluster centres with their (pos, neg); NaN marks a cluster no scorer has answered for yet."""
        if clusters is None:  # a step decided on timeout without its clusters
            return np.empty((0, 2)), np.empty(0), np.empty(0)
        n = len(clusters.clusters)
        centers = np.array([(c.center_x_m, c.center_y_m) for c in clusters.clusters], dtype=np.float64).reshape(n, 2)
        pos = np.full(n, np.nan)
        neg = np.full(n, np.nan)
        for i, cluster in enumerate(clusters.clusters):
            both = combined_scores(self.plan.scores.get(cluster.key), self.plan.local_scores.get(cluster.key),
                                   self.settings.llm_weight)
            if both is not None:
                pos[i], neg[i] = both
        return centers, pos, neg

    def _desired_yaw(self, field_of: Callable[[bool], DistanceField | None], spec: GridSpec, pose: Pose2D,
                     straight: bool = False) -> float | None:
        """Where the path to the last target leads from here (straight at it if no field reaches it).

        straight: the bearing to the target itself. Near the goal the path replanned round a fresh
        collision patch is the detour the escape is there to avoid."""
        if self.plan.last_target is None:
            return None
        x_m, y_m = self.plan.last_target
        if straight:
            return math.atan2(y_m - pose.y_m, x_m - pose.x_m)
        row, col = spec.world_to_cell(x_m, y_m)
        for tight in (False, True):
            field_ = field_of(tight)
            if field_ is not None and np.isfinite(field_.distance_at(int(row), int(col))):
                path = field_.path_to(int(row), int(col))
                xs, ys = spec.cell_to_world(path[:, 0], path[:, 1])
                return path_bearing(pose, np.stack([xs, ys], axis=1), self.settings.lookahead_m)
        return math.atan2(y_m - pose.y_m, x_m - pose.x_m)

    def _follow(self, field_: DistanceField, spec: GridSpec, pose: Pose2D, target: tuple[int, int]) -> Action:
        path = field_.path_to(int(target[0]), int(target[1]))
        xs, ys = spec.cell_to_world(path[:, 0], path[:, 1])
        return next_action(pose, np.stack([xs, ys], axis=1), self.settings.lookahead_m,
                           self.settings.turn_threshold_deg)

    @staticmethod
    def _target_xy(spec: GridSpec, cell: tuple[int, int]) -> dict[str, float]:
        x, y = spec.cell_to_world(cell[0], cell[1])
        return {"target_x_m": float(x), "target_y_m": float(y)}

    def scores_in_use(self) -> dict[str, Any]:
        """GET /scores: this episode's scores per cluster key and where they came from (llm, embedding, both)."""
        plan = self.plan
        if plan is None:
            return {"episode_id": None, "clusters": []}
        remote, local = dict(plan.scores), dict(plan.local_scores)  # copies: the loop thread writes them
        rows = []
        for key in sorted(set(remote) | set(local))[:SCORES_LISTED]:
            pos, neg = combined_scores(remote.get(key), local.get(key), self.settings.llm_weight)
            source = "both" if key in remote and key in local else "llm" if key in remote else "embedding"
            rows.append({"key": key, "source": source, "pos": pos, "neg": neg})
        return {"episode_id": plan.episode_id, "llm_weight": self.settings.llm_weight, "clusters": rows}

    def state(self) -> dict[str, Any]:
        plan = self.plan
        recent = np.array(self.decision_s) * 1000 if self.decision_s else np.zeros(1)
        return {"service": self.name, "policy": self.settings.policy, "scores_wait_s": self.settings.scores_wait_s,
                "episode_id": plan.episode_id if plan else None, "goal": plan.goal if plan else None,
                "steps": plan.steps if plan else 0, "outcome": plan.outcome if plan else None,
                "path_length_m": round(plan.path_length_m, 3) if plan else 0.0,
                "subgoal": plan.last_subgoal if plan else {}, "scored_clusters": len(plan.scores) if plan else 0,
                "locally_scored_clusters": len(plan.local_scores) if plan else 0,
                "local_embedding": self.embedder.describe() if self.embedder else None,
                "answered_sets": len(plan.answered_sets) if plan else 0,
                "decision_ms": {"mean": round(float(recent.mean()), 3),
                                "p50": round(float(np.percentile(recent, 50)), 3),
                                "p99": round(float(np.percentile(recent, 99)), 3), "count": len(self.decision_s)}}
