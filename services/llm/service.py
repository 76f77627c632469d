"""LLM service shell: polls a language model about each robot's new cluster sets, off the control loop.

It listens to the clusters of every robot (``lfg/*/map/clusters``). Each distinct cluster set (by
`Clusters.set_key`) is answered once per episode: from the SQLite cache at once, or by the scorer
on an asyncio loop in a worker thread, so a slow model never holds up the bus. Per robot at most
one set is being asked and one waits; a newer set replaces the waiting one, and the one being
asked is cancelled when the episode changes or when it shares no cluster with the newest set (its
scores could match nothing the planner will see). Answers go out on ``lfg/<robot>/llm/scores``
with the clusters keyed by content; clusters that could not be scored are listed as unscored.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
import time
from collections import Counter as Tally
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import Counter, Gauge, Histogram

from services.llm.backends import OpenAIChatClient
from services.llm.cache import AnswerCache
from services.llm.embedded import EmbeddedLlamaServer, EmbeddedModelError
from services.llm.prompts import ClusterDescription, describe_clusters
from services.llm.scorer import ClusterScorer
from services.llm.scorers import scorer_row
from services.llm.scorers.base import SamplingSettings, SetScores
from services.llm.settings import LlmSettings
from shared.embedding import checked_embedding_settings, load_embedding_scorer
from shared.keys import ANY_ROBOT, LLM_USAGE, Stream
from shared.logs import OnceEvery
from shared.messages import Clusters, ClusterScore, GoalSighting, LlmUsage, LlmUsageQuery, Scores
from shared.runner import ServiceContext, ServiceShell, ServiceStartError

log = logging.getLogger(__name__)

ANSWERED_SETS_KEPT = 4096
EPISODES_KEPT = 256  # per-episode usage kept for queries


@dataclass
class _Job:
    robot_id: str
    episode_id: str
    frame_id: int
    goal: str
    set_key: str
    clusters: list[ClusterDescription]
    all_keys: list[str]  # every cluster of the message, shown to the model or not
    future: concurrent.futures.Future | None = None


@dataclass
class _RobotQueue:
    heard_s: float
    tokens: float  # the rate limit's bucket: sets that may go to the model now
    refilled_s: float
    running: _Job | None = None
    waiting: _Job | None = None
    episode_id: str | None = None
    answered: set[str] = field(default_factory=set)
    goal_in_map: bool = False  # the episode's goal has been sighted: nothing more to poll about


class LlmService(ServiceShell):
    name = "llm"
    tick_interval_s = 0.5

    def __init__(self, settings: LlmSettings) -> None:
        self.settings = settings
        self.needs = scorer_row(settings.variant).needs
        self.embedding_settings = checked_embedding_settings() if self.needs == "embedding" else None
        self.robots: dict[str, _RobotQueue] = {}
        self.outcomes_counted: dict[str, set[str]] = {}  # robot: outcomes it has series for on /metrics
        self.embedded: EmbeddedLlamaServer | None = None
        self.client: OpenAIChatClient | None = None
        self.loop = asyncio.new_event_loop()
        self._loop_thread = threading.Thread(target=self.loop.run_forever, name="llm-asyncio", daemon=True)
        self.totals: Tally[str] = Tally()
        # (robot, episode) -> requests, tokens, sets_scored, sets_cached, sets_cancelled; the asyncio thread
        # adds requests and tokens as replies come back, hence the lock
        self.usage: dict[tuple[str, str], Tally[str]] = {}
        self._usage_lock = threading.Lock()
        self._warn = OnceEvery(100)

    # ------------------------------------------------------------------ start and stop

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        s = self.settings
        r = ctx.registry
        self.sets = Counter("lfg_llm_cluster_sets_total", "Cluster sets by robot and what became of them",
                            ["robot", "outcome"], registry=r)
        self.robot_requests = Counter("lfg_llm_robot_requests_total", "Model requests spent on a robot's sets",
                                      ["robot"], registry=r)
        self.robot_tokens = Counter("lfg_llm_robot_tokens_total", "Model tokens spent on a robot's sets, prompt "
                                    "and completion apart", ["robot", "kind"], registry=r)
        self.replies = Counter("lfg_llm_replies_total", "Model replies by parse status", ["status"], registry=r)
        self.failures = Counter("lfg_llm_failed_requests_total", "Requests that got no reply after retries",
                                ["reason"], registry=r)
        self.set_seconds = Histogram("lfg_llm_set_seconds", "Time to score one cluster set",
                                     buckets=(0.01, 0.1, 0.5, 1, 2, 5, 10, 20, 60, 120), registry=r)
        self.in_flight = Gauge("lfg_llm_sets_in_flight", "Cluster sets being scored now", registry=r)
        self.refused = Counter("lfg_llm_refused_total", "Cluster messages not scored: robot not allowed",
                               ["reason"], registry=r)
        self.forgotten = Counter("lfg_llm_robots_forgotten_total", "Robots forgotten after a silence", registry=r)
        self.allowed = s.allowed_robots(ctx.robot_id)
        # only a chat model spends (money, a GPU): the other scorers answer in milliseconds on this machine
        self.sets_per_s = s.max_sets_per_min / 60.0 if self.needs == "chat" else 0.0
        embedder = None
        if self.needs == "embedding":
            embedder = load_embedding_scorer(self.embedding_settings)
            model_name = embedder.model_name
        else:
            model_name = self._start_backend(r) if self.needs == "chat" else "none"
        self.cache = AnswerCache(s.cache_path)
        self.scorer = ClusterScorer(
            s.variant, self.client, model_name,
            SamplingSettings(n_samples=s.n_samples, temperature=s.temperature, max_tokens=s.max_tokens, seed=s.seed,
                             reasonings_kept=s.reasonings_kept, samples_per_request=s.request_samples()),
            cache=self.cache, count_reply=lambda st: self.replies.labels(st).inc(),
            count_error=lambda reason: self.failures.labels(reason).inc(), embedder=embedder)
        self._loop_thread.start()
        ctx.subscribe(Stream.CLUSTERS, self.on_clusters, robot=ANY_ROBOT)
        ctx.subscribe(Stream.GOAL_SIGHTING, self.on_goal_sighting, robot=ANY_ROBOT)
        ctx.queryable(LLM_USAGE, LlmUsageQuery, self.on_usage_query, robot=ANY_ROBOT)
        log.info("llm scorer ready", extra={"variant": s.variant, "backend": s.backend, "model": model_name})

    def _start_backend(self, registry: Any) -> str:
        s = self.settings
        if s.backend == "embedded":
            self.embedded = EmbeddedLlamaServer(s.gguf_path, n_parallel=s.embedded_parallel,
                                                ctx_per_slot=s.embedded_ctx_per_slot, n_threads=s.embedded_threads,
                                                cache_prompt=s.embedded_cache_prompt)
            try:
                base_url = self.embedded.start()
            except EmbeddedModelError as exc:
                raise ServiceStartError(str(exc)) from None
            model, api_key = self.embedded.model_name, None
        else:
            base_url, model = s.base_url, s.model
            api_key = s.api_key.get_secret_value() if s.api_key else None
        self.client = OpenAIChatClient(base_url, model, api_key, timeout_s=s.timeout_s, max_retries=s.max_retries,
                                       backoff_s=s.backoff_s, max_retry_after_s=s.max_retry_after_s,
                                       concurrency=s.concurrency, registry=registry)
        return model

    def close(self) -> None:
        for robot in self.robots.values():
            for job in (robot.running, robot.waiting):
                if job and job.future:
                    job.future.cancel()
        if self.client is not None and self.loop.is_running():
            try:
                asyncio.run_coroutine_threadsafe(self.client.aclose(), self.loop).result(timeout=5)
            except (concurrent.futures.TimeoutError, RuntimeError):
                pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        if self.embedded is not None:
            self.embedded.stop()
        if hasattr(self, "cache"):
            self.cache.close()

    # ------------------------------------------------------------------ inputs

    def _robot(self, robot_id: str) -> _RobotQueue | None:
        """The robot's queue, heard now; None for a robot this service does not score for."""
        if self.allowed is not None and robot_id not in self.allowed:
            self.refused.labels("robot_not_allowed").inc()
            if self._warn("robot_not_allowed"):
                log.warning("clusters of a robot not in LFG_LLM_ROBOTS ignored", extra={"robot_id": robot_id})
            return None
        now = time.monotonic()
        robot = self.robots.get(robot_id)
        if robot is None:
            robot = self.robots[robot_id] = _RobotQueue(heard_s=now, tokens=self.settings.max_sets_per_min,
                                                        refilled_s=now)
        robot.heard_s = now
        return robot

    def _follow_episode(self, robot: _RobotQueue, episode_id: str) -> None:
        if robot.episode_id != episode_id:
            robot.episode_id = episode_id
            robot.answered.clear()
            robot.goal_in_map = False
            robot.waiting = None
            if robot.running is not None:
                self._cancel(robot.running, "episode_changed")

    def on_goal_sighting(self, sighting: GoalSighting) -> None:
        """Once the goal is in the map the planner heads for it and no score can change its path: stop polling
        (later sets get an answer with every cluster unscored, which costs nothing)."""
        robot = self._robot(sighting.robot_id)
        if robot is None:
            return
        self._follow_episode(robot, sighting.episode_id)
        robot.goal_in_map = True
        waiting, running, robot.waiting = robot.waiting, robot.running, None
        # answered at once, all unscored, as the sets that come after; a set whose asking could not be cancelled
        # any more is answered by its own scores (_finished)
        if running is not None and self._cancel(running, "goal_in_map"):  # counted as cancelled_goal_in_map
            self._answer_unasked(running)
        if waiting is not None:
            self._count_set(waiting.robot_id, "goal_in_map")
            self._answer_unasked(waiting)

    def on_clusters(self, message: Clusters) -> None:
        robot = self._robot(message.robot_id)
        if robot is None or message.goal_category is None or not message.clusters:
            return
        self._follow_episode(robot, message.episode_id)
        set_key = message.set_key()
        queued = [j.set_key for j in (robot.running, robot.waiting) if j is not None]
        if set_key in robot.answered or set_key in queued:
            return
        clusters = [] if robot.goal_in_map else describe_clusters(message.clusters, self.settings.max_clusters,
                                                                  self.settings.max_labels_per_cluster)
        job = _Job(message.robot_id, message.episode_id, message.frame_id, message.goal_category, set_key,
                   clusters, [c.key for c in message.clusters])
        if robot.goal_in_map:  # answered at no cost, all unscored: a planner that waits for it goes on at once
            self._count_set(message.robot_id, "goal_in_map")
            self._answer_unasked(job)
            return
        if not clusters:
            self._publish(job, SetScores([], [], []))
            return
        hit = self.scorer.cached(job.goal, clusters)
        if hit is not None:
            self._count_set(message.robot_id, "cached")
            self._publish(job, hit)
            return
        self._enqueue(robot, job)

    def _enqueue(self, robot: _RobotQueue, job: _Job) -> None:
        """Ask the model about `job` now if the robot's slot and rate limit allow, else let it wait (replacing
        an older waiting set: only the newest matters)."""
        if robot.running is not None and not set(robot.running.all_keys) & set(job.all_keys):
            self._cancel(robot.running, "disjoint")
        if robot.running is None:
            if self._spend(robot):
                self._start(robot, job)
                return
            self._count_set(job.robot_id, "rate_limited")
        if robot.waiting is not None:
            self._count_set(job.robot_id, "superseded")
        robot.waiting = job

    def _spend(self, robot: _RobotQueue) -> bool:
        """Take one set from the robot's rate limit; False: it must wait (tick starts it when it may)."""
        if self.sets_per_s <= 0:
            return True
        now = time.monotonic()
        robot.tokens = min(self.settings.max_sets_per_min, robot.tokens + (now - robot.refilled_s) * self.sets_per_s)
        robot.refilled_s = now
        if robot.tokens < 1:
            return False
        robot.tokens -= 1
        return True

    def tick(self, now_s: float) -> None:
        for robot_id, robot in list(self.robots.items()):
            if now_s - robot.heard_s > self.settings.forget_robot_after_s:
                for job in (robot.running, robot.waiting):
                    if job is not None and job.future is not None:
                        job.future.cancel()
                del self.robots[robot_id]
                self._forget_metrics(robot_id)
                self.forgotten.inc()
                log.info("robot forgotten after its silence", extra={"robot_id": robot_id})
                continue
            if robot.running is None and robot.waiting is not None and self._spend(robot):
                waiting, robot.waiting = robot.waiting, None
                self._start(robot, waiting)

    def _count_set(self, robot_id: str, outcome: str) -> None:
        self.sets.labels(robot_id, outcome).inc()
        self.outcomes_counted.setdefault(robot_id, set()).add(outcome)

    def _forget_metrics(self, robot_id: str) -> None:
        """A forgotten robot's series leave /metrics too, so a fleet that comes and goes does not pile them up."""
        for outcome in self.outcomes_counted.pop(robot_id, set()):
            self.sets.remove(robot_id, outcome)
        self.robot_requests.remove(robot_id)  # no error for a robot that never spent anything
        for kind in ("prompt", "completion"):
            self.robot_tokens.remove(robot_id, kind)

    def _count_usage(self, job: _Job, **counts: int) -> None:
        with self._usage_lock:
            key = (job.robot_id, job.episode_id)
            if key not in self.usage and len(self.usage) >= EPISODES_KEPT:
                del self.usage[next(iter(self.usage))]
            self.usage.setdefault(key, Tally()).update(counts)

    def on_usage_query(self, query: LlmUsageQuery) -> LlmUsage:
        with self._usage_lock:
            counts = dict(self.usage.get((query.robot_id, query.episode_id), {}))
        return LlmUsage(robot_id=query.robot_id, seq=query.seq, stamp_s=time.time(), episode_id=query.episode_id,
                        **counts)

    def _cancel(self, job: _Job, why: str) -> bool:
        """Cancel a set being asked; False when it has finished already (its answer is on its way)."""
        cancelled = job.future is not None and job.future.cancel()
        if cancelled:
            self._count_set(job.robot_id, f"cancelled_{why}")
            self._count_usage(job, sets_cancelled=1)
        robot = self.robots.get(job.robot_id)
        if robot is not None and robot.running is job:
            robot.running = None
        return cancelled

    def _start(self, robot: _RobotQueue, job: _Job) -> None:
        robot.running = job
        self.in_flight.inc()
        def on_reply(prompt_tokens: int, completion_tokens: int) -> None:
            # the asyncio thread: the tally has its lock, counters are thread-safe
            self._count_usage(job, requests=1, tokens=prompt_tokens + completion_tokens, prompt_tokens=prompt_tokens)
            self.robot_requests.labels(job.robot_id).inc()
            self.robot_tokens.labels(job.robot_id, "prompt").inc(prompt_tokens)
            self.robot_tokens.labels(job.robot_id, "completion").inc(completion_tokens)

        job.future = asyncio.run_coroutine_threadsafe(self.scorer.compute(job.goal, job.clusters, on_reply),
                                                      self.loop)
        job.future.add_done_callback(lambda future: self.ctx.call_soon(lambda: self._finished(job, future)))

    def _finished(self, job: _Job, future: concurrent.futures.Future) -> None:
        """On the loop thread: publish the answer and start the set that waited."""
        self.in_flight.dec()
        robot = self.robots.get(job.robot_id)
        if robot is None:  # forgotten meanwhile
            return
        if robot.running is job:
            robot.running = None
        if not future.cancelled():
            exc = future.exception()
            if exc is not None:
                self._count_set(job.robot_id, "error")
                log.error("scoring failed", extra={"robot_id": job.robot_id, "detail": repr(exc)[:300]})
            elif job.episode_id == robot.episode_id:
                result: SetScores = future.result()
                self.set_seconds.observe(result.latency_s)
                self._count_set(job.robot_id, "scored" if not result.unscored() else "unscored")
                self._publish(job, result)
        if robot.running is None and robot.waiting is not None and self._spend(robot):
            waiting, robot.waiting = robot.waiting, None
            self._start(robot, waiting)

    def _answer_unasked(self, job: _Job) -> None:
        """The goal is in the map: every cluster unscored, at no cost, so a planner that waits goes on."""
        self._publish(job, SetScores([], [], []), asked=False)

    def _publish(self, job: _Job, result: SetScores, asked: bool = True) -> None:
        """Publish an answer; `asked=False`: one given without asking (the goal is in the map), not a scored set."""
        robot = self.robots[job.robot_id]
        robot.answered.add(job.set_key)
        if asked:
            self._count_usage(job, **({"sets_cached": 1} if result.cached else {"sets_scored": 1}))
        if len(robot.answered) > ANSWERED_SETS_KEPT:
            robot.answered.clear()
        scored = result.scored()
        scored_keys = {key for key, _, _ in scored}
        self.totals["published"] += 1
        self.totals["llm_requests"] += result.requests
        self.totals["llm_tokens"] += result.tokens
        self.ctx.publish(
            Stream.SCORES, Scores, robot=job.robot_id, episode_id=job.episode_id, frame_id=job.frame_id,
            goal_category=job.goal, variant=self.settings.variant, set_key=job.set_key,
            scores=[ClusterScore(key=k, pos=p, neg=n) for k, p, n in scored],
            unscored=[k for k in job.all_keys if k not in scored_keys], reasonings=result.reasonings,
            llm_requests=result.requests, llm_tokens=result.tokens, llm_prompt_tokens=result.prompt_tokens,
            cached=result.cached,
            latency_s=round(result.latency_s, 4))

    # ------------------------------------------------------------------ inspection

    def state(self) -> dict[str, Any]:
        s = self.settings
        return {"service": self.name, "variant": s.variant, "backend": s.backend,
                "base_url": self.client.base_url if self.client else None,
                "scorer": self.scorer.describe() if hasattr(self, "scorer") else {},
                "client": self.client.stats() if self.client else {}, "totals": dict(self.totals),
                "allowed_robots": sorted(self.allowed) if self.allowed is not None else "*",
                "max_sets_per_min": s.max_sets_per_min if self.sets_per_s > 0 else None,
                "robots": {rid: {"episode_id": r.episode_id, "answered_sets": len(r.answered),
                                 "silent_s": round(time.monotonic() - r.heard_s, 1),
                                 "running": r.running.set_key if r.running else None,
                                 "waiting": r.waiting.set_key if r.waiting else None}
                           for rid, r in self.robots.items()}}
