"""Planner shell: frontier-based exploration whose every choice is an argmax of h(f).

Each step it gathers the mapping service's messages of one frame (step.py), decides on them (decision.py:
the goal, else argmax h(f) over the frontiers, paper "Instantiating LFG") and publishes the action. The
language scores of h(f), from the llm service and in hybrid mode from the planner's own embedding model,
are kept by cluster content (scorebook.py); unscored clusters leave h(f) = -dist(f, p), so with no
scorer this is FBE.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from functools import partial
from typing import Any

import numpy as np
from fastapi import APIRouter
from prometheus_client import Counter, Histogram

from services.planner.decision import Decider
from services.planner.episode import EpisodePlan, scores_use
from services.planner.step import StepInputs
from shared.actions import Action
from shared.bus import EarlyInputs
from shared.config import PlannerSettings
from shared.embedding import EmbeddingScorer, checked_embedding_settings, load_embedding_scorer
from shared.geometry import GridSpec, Pose2D
from shared.keys import Stream
from shared.messages import (
    ActionCommand,
    Clusters,
    EpisodeResult,
    EpisodeStatus,
    Frontiers,
    GoalSighting,
    MapGrid,
    Scores,
    Subgoal,
    Task,
    TimeoutKind,
)
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)

SCORES_LISTED = 512  # by GET /scores
EARLY_SCORES_EPISODES = 4  # episodes whose scores are kept before their first map message


class PlannerService(ServiceShell):
    name = "planner"

    def __init__(self, settings: PlannerSettings) -> None:
        self.settings = settings
        self.decider = Decider.from_settings(settings)
        # the controllers the decisions use, which the shell resets per episode and feeds each step's outcome
        self.collisions, self.escape = self.decider.collisions, self.decider.escape
        self.plan: EpisodePlan | None = None
        self.goals: dict[str, str] = {}
        self.finished: set[str] = set()
        # Scores can overtake the first map message of their episode (they come by another route, from
        # the llm service): kept until the episode's plan exists, or a lockstep step would wait for them
        # until its scores wait ran out.
        self.early_scores: EarlyInputs[Scores] = EarlyInputs(EARLY_SCORES_EPISODES)
        self.inputs: dict[int, StepInputs] = {}
        self.uses_scores = settings.policy != "fbe"
        self.waits_for_scores = self.uses_scores and settings.scores_wait_s > 0
        self.decision_s: deque[float] = deque(maxlen=10_000)
        self.embedder: EmbeddingScorer | None = None
        self.embedding_settings = checked_embedding_settings() if settings.local_embedding and self.uses_scores \
            else None

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        counter, histogram = partial(Counter, registry=ctx.registry), partial(Histogram, registry=ctx.registry)
        self.decide_seconds = histogram("lfg_planner_decision_seconds", "Time to choose one action",
                                        buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5))
        self.actions_total = counter("lfg_planner_actions_total", "Actions sent", ["action"])
        self.incomplete = counter("lfg_planner_incomplete_steps_total", "Steps decided without every input")
        self.collisions_forgotten = counter("lfg_planner_collision_maps_cleared_total",
                                            "Collision patches dropped because they hid every frontier or "
                                            "covered the robot's own cell")
        self.stale = counter("lfg_planner_stale_inputs_total", "Inputs of other episodes or decided frames")
        self.scores_received = counter("lfg_planner_scores_received_total", "Score messages by use", ["outcome"])
        self.tight_plans = counter("lfg_planner_tight_plans_total",
                                   "Frontier choices made on the tight map (no safety margin) because the "
                                   "inflated one left no frontier reachable")
        self.escapes = counter("lfg_planner_escape_actions_total",
                               "Actions of the heading escape: trying other headings where forward steps kept "
                               "being blocked", ["action"])
        self.turn_backs_total = counter("lfg_planner_turn_backs_total",
                                        "Unreached frontier targets left for one behind the robot")
        self.scores_wait_timeouts = counter("lfg_planner_scores_wait_timeouts_total",
                                            "Steps decided without the scores they waited for")
        if self.embedding_settings is not None:
            self.embedder = load_embedding_scorer(self.embedding_settings)
            self.local_sets = counter("lfg_planner_local_embedding_sets_total", "Cluster sets scored on the robot")
            self.local_seconds = histogram("lfg_planner_local_embedding_seconds", "Time to score one set on the robot",
                                           buckets=(0.001, 0.005, 0.01, 0.05, 0.1, 0.5, 1))
        router = APIRouter()
        router.add_api_route("/scores", self.scores_in_use, methods=["GET"])
        ctx.add_routes(router)
        for stream, handler in ((Stream.TASK, self.on_task), (Stream.MAP_GRID, partial(self._receive, "grid")),
                                (Stream.CLUSTERS, self.on_clusters),
                                (Stream.FRONTIERS, partial(self._receive, "frontiers")),
                                (Stream.GOAL_SIGHTING, partial(self._receive, "goal")),
                                (Stream.SCORES, self.on_scores), (Stream.RESULT, self.on_result)):
            ctx.subscribe(stream, handler)

    # ------------------------------------------------------------------ inputs

    def on_result(self, result: EpisodeResult) -> None:
        """The sim ended an episode (max steps, aborted): nothing more is expected for it."""
        self.finished.add(result.episode_id)

    def on_task(self, task: Task) -> None:
        self.goals[task.episode_id] = task.goal_category
        if self.plan and self.plan.episode_id == task.episode_id:
            self.plan.goal = task.goal_category

    def _slot(self, episode_id: str, frame_id: int) -> StepInputs | None:
        """The step of this frame, opening its episode's plan on its first message; None for a stale one."""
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
        return self.inputs.setdefault(frame_id, StepInputs(time.monotonic()))

    def _receive(self, attribute: str, message: MapGrid | Clusters | Frontiers | GoalSighting) -> None:
        """A map message (attribute: its step.STEP_MESSAGES name); decides its step once that is ready."""
        slot = self._slot(message.episode_id, message.frame_id)
        if slot is None:
            return
        slot.receive(attribute, message, time.monotonic())
        if slot.map_complete_s is not None and self._scores_ready(slot):
            self._decide(message.frame_id)

    def _scores_ready(self, slot: StepInputs) -> bool:
        """Lockstep with a scores wait (paper's synchronous use): a new cluster set waits for its scores."""
        return not self.waits_for_scores or not self.plan.awaits_scores(slot.clusters)

    def on_clusters(self, message: Clusters) -> None:
        if self.embedder is not None:
            self._score_locally(message)
        self._receive("clusters", message)

    def _score_locally(self, message: Clusters) -> None:
        """Hybrid: embedding scores for a new set at once, so the robot never lacks a heuristic."""
        if self._slot(message.episode_id, message.frame_id) is None:
            return
        request = self.plan.embedding_request(message)
        if request is None:
            return
        result = self.embedder.score(request.goal, request.labels)
        self.plan.take_local(request, result.pos, result.neg)
        self.local_sets.inc()
        self.local_seconds.observe(result.latency_s)

    def on_scores(self, message: Scores) -> None:
        use = scores_use(message, self.plan, self.finished) if self.uses_scores else "ignored_fbe"
        if use != "used":
            self.scores_received.labels(use).inc()
            if use == "early":
                self.early_scores.keep(message.episode_id, message)
            return
        self._take_scores(message)
        for frame_id in sorted(self.inputs):
            slot = self.inputs.get(frame_id)
            if slot is not None and slot.map_complete_s is not None and self._scores_ready(slot):
                self._decide(frame_id)

    def _take_scores(self, message: Scores) -> None:
        self.scores_received.labels("used").inc()
        self.plan.take(message)

    def expected_inputs(self) -> dict[Stream, float]:
        """While an episode runs the map comes every step; scores may be awaited as long as the step waits."""
        if self.plan is None or self.plan.outcome != "running" or self.plan.episode_id in self.finished:
            return {}
        return {Stream.MAP_GRID: self.settings.input_silence_s + self.settings.scores_wait_s}

    def tick(self, now_s: float) -> None:
        """Decide a step whose inputs did not all arrive in time, with what it has."""
        for frame_id, slot in sorted(self.inputs.items()):
            if frame_id not in self.inputs:  # decided in this loop already
                continue
            timed_out = slot.overdue(now_s, self.settings.scores_wait_s, self.settings.inputs_wait_s)
            if timed_out is not None:
                (self.scores_wait_timeouts if timed_out == "scores" else self.incomplete).inc()
                self._decide(frame_id, timed_out=timed_out)

    # ------------------------------------------------------------------ decision

    def _decide(self, frame_id: int, timed_out: TimeoutKind | None = None) -> None:
        """`timed_out` names the input the step stopped waiting for ("scores" or "inputs")."""
        plan = self.plan
        slot = self._take_step(frame_id, timed_out)
        started = time.perf_counter()
        pose, full_spec = slot.grid.pose.to_pose(), slot.grid.grid.to_spec()
        plan.arrive(pose, full_spec, slot.goal, self.collisions, self.escape)
        action, subgoal = self._choose(slot, pose, full_spec)
        if plan.note_subgoal(pose, subgoal, self.settings.target_reached_m):
            self.turn_backs_total.inc()
        elapsed = time.perf_counter() - started
        self.decide_seconds.observe(elapsed)
        self.decision_s.append(elapsed)
        plan.end_step(pose, action)
        if log.isEnabledFor(logging.DEBUG):  # a line per step: for tracing an episode, off by default
            log.debug("decision", extra=plan.trace(pose, action, subgoal))
        if action == Action.STOP:
            self.inputs.clear()
        self._publish(frame_id, action, subgoal)

    def _take_step(self, frame_id: int, timed_out: TimeoutKind | None) -> StepInputs:
        """The frame's inputs, counted as decided; older frames can no longer be acted on: the robot has moved."""
        plan = self.plan
        slot = self.inputs.pop(frame_id)
        plan.count_given_up(slot.given_up(timed_out))
        for old in [f for f in self.inputs if f < frame_id]:
            del self.inputs[old]
        plan.decided.add(frame_id)
        return slot

    def _choose(self, slot: StepInputs, pose: Pose2D, full_spec: GridSpec) -> tuple[Action, dict[str, Any]]:
        """The paper's loop body (decision.Decider), with what it met on the way counted and logged."""
        scores = self.plan.cluster_scores(slot.clusters, self.settings.llm_weight)
        decision = self.decider.decide(slot, pose, full_spec, self.plan, scores)
        for detail in decision.pathing_errors:
            log.warning("no distance field", extra={"detail": detail})
        if decision.patches_forgotten:
            self.collisions_forgotten.inc(decision.patches_forgotten)
        if decision.tight_plan:
            self.tight_plans.inc()
        if decision.escape_action is not None:
            self.escapes.labels(decision.escape_action.name).inc()
        return decision.action, decision.subgoal

    def _publish(self, frame_id: int, action: Action, subgoal: dict[str, Any]) -> None:
        self.actions_total.labels(action.name).inc()
        common = {"episode_id": self.plan.episode_id, "frame_id": frame_id}
        self.ctx.publish(Stream.ACTION, ActionCommand, action=action, **common)
        self.ctx.publish(Stream.SUBGOAL, Subgoal, **subgoal, **common)
        self.ctx.publish(Stream.STATUS, EpisodeStatus, **self.plan.status(), **common)

    # ------------------------------------------------------------------ REST

    def scores_in_use(self) -> dict[str, Any]:
        """GET /scores: this episode's scores per cluster key and where they came from (llm, embedding, both)."""
        plan = self.plan
        if plan is None:
            return {"episode_id": None, "clusters": []}
        return {"episode_id": plan.episode_id, "llm_weight": self.settings.llm_weight,
                "clusters": plan.listing(self.settings.llm_weight, SCORES_LISTED)}

    def state(self) -> dict[str, Any]:
        plan = self.plan
        recent = np.array(self.decision_s) * 1000 if self.decision_s else np.zeros(1)
        return {"service": self.name, "policy": self.settings.policy, "scores_wait_s": self.settings.scores_wait_s,
                "episode_id": plan.episode_id if plan else None, "goal": plan.goal if plan else None,
                "steps": plan.steps if plan else 0, "outcome": plan.outcome if plan else None,
                "path_length_m": round(plan.path_length_m, 3) if plan else 0.0,
                "subgoal": {k: v for k, v in plan.last_subgoal.items() if k != "frontier_h"} if plan else {},
                "scored_clusters": len(plan.scores) if plan else 0,
                "locally_scored_clusters": len(plan.local_scores) if plan else 0,
                "local_embedding": self.embedder.describe() if self.embedder else None,
                "answered_sets": len(plan.answered_sets) if plan else 0,
                "decision_ms": {"mean": round(float(recent.mean()), 3),
                                "p50": round(float(np.percentile(recent, 50)), 3),
                                "p99": round(float(np.percentile(recent, 99)), 3), "count": len(self.decision_s)}}
