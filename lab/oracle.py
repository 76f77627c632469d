"""The oracle upper bound of the benchmark: cluster scores read off the simulator's ground truth.

Only the benchmark (`lfg eval`) uses it; no method the robot runs may. A cluster is a good place
to search (pos = 1, neg = 0) when its centre lies in a room that holds a goal instance, or within
`radius_m` of one (the Gibson maps have no rooms); every other cluster gets pos = 0, neg = 1
(`oracle`) or neg = 0 (`oracle-positive`, which never steers the robot away from a place). It
answers on the bus exactly as the LLM service does, so the planner cannot tell the difference.

Scorers of known quality come from the same truth: `noisy_oracle_scores` mixes it with noise so that a
relevant cluster outscores an irrelevant one with a chosen chance, the score AUC (`oracle@auc0.7`; the
`anti-oracle` at 0.2 is confidently wrong). They measure how much knowledge the planner turns into gain.

`ScoreAudit` uses the same truth the other way round: it listens to the scores any method's scorer
publishes and pairs each cluster's last score with its truth, so the benchmark can say how much a
scorer knows (the report's score AUC), apart from how the planner turned that into a path.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence

import numpy as np
import zenoh
from scipy import stats

from services.llm.scorers.random_scores import rng_for
from services.sim.episodes import goal_mask
from services.sim.world import NO_ROOM, World
from shared.geometry import CameraModel
from shared.keys import Stream, key_expr
from shared.messages import Clusters, ClusterScore, DecodeError, Scores, decode, encode

ORACLE_RADIUS_M = 3.0


def goal_points(world: World, goal: str, camera: CameraModel | None = None) -> np.ndarray:
    """World coordinates [N, 2] of the cells of the goal instances that count (with the camera: those it can
    see), for drawing an episode's goals over the robot's map."""
    rows, cols = np.nonzero(goal_mask(world, goal, camera))
    return np.column_stack(world.grid.cell_to_world(rows, cols)) if rows.size else np.zeros((0, 2))


def oracle_scores(world: World, goal: str, centers_xy: np.ndarray, radius_m: float = ORACLE_RADIUS_M,
                  camera: CameraModel | None = None) -> np.ndarray:
    """pos per cluster centre [C]: 1 where the centre shares a room with, or lies near, a goal instance
    (with the robot's camera: one it can see, as the episode's success counts them)."""
    centers = np.asarray(centers_xy, dtype=np.float64).reshape(-1, 2)
    rows, cols = np.nonzero(goal_mask(world, goal, camera))
    if rows.size == 0 or centers.size == 0:
        return np.zeros(len(centers))
    goal_x, goal_y = world.grid.cell_to_world(rows, cols)
    gap = np.hypot(centers[:, None, 0] - goal_x[None, :], centers[:, None, 1] - goal_y[None, :]).min(axis=1)
    near = gap <= radius_m
    goal_rooms = set(np.unique(world.room_of_cell[rows, cols]).tolist()) - {NO_ROOM}
    if goal_rooms:
        r, c = world.grid.world_to_cell(centers[:, 0], centers[:, 1])
        inside = (r >= 0) & (r < world.grid.rows) & (c >= 0) & (c < world.grid.cols)
        rooms = np.full(len(centers), NO_ROOM)
        rooms[inside] = world.room_of_cell[r[inside], c[inside]]
        near |= np.isin(rooms, list(goal_rooms))
    return near.astype(np.float64)


def noisy_oracle_scores(truth: np.ndarray, keys: Sequence[str], goal: str, target_auc: float,
                        seed: int = 0) -> np.ndarray:
    """pos per cluster of known quality: Phi(d (2t - 1) + e) with e ~ N(0, 1) drawn from (seed, goal, cluster key),
    so that a cluster keeps its draw wherever and whenever it is scored. Two normals d apart on each side of 0
    put a relevant cluster above an irrelevant one with chance Phi(sqrt(2) d), hence d = Phi^-1(auc) / sqrt(2):
    0.5 is noise alone, below 0.5 a scorer that is wrong more often than not."""
    if not 0.0 < target_auc < 1.0:
        raise ValueError(f"a noisy oracle's AUC lies strictly between 0 and 1, got {target_auc}")
    separation = float(stats.norm.ppf(target_auc)) / math.sqrt(2.0)
    noise = np.array([rng_for(f"{seed}|{goal}|{key}").standard_normal() for key in keys])
    signs = np.where(np.asarray(truth, dtype=np.float64) > 0.5, 1.0, -1.0)
    return stats.norm.cdf(separation * signs + noise)


def oracle_answer(truth: np.ndarray, keys: Sequence[str], goal: str, negatives: bool = True,
                  target_auc: float | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(pos, neg) per cluster from its truth: the truth itself, or with `target_auc` mixed with noise to that
    quality; neg = 1 - pos, or 0 without negatives."""
    pos = np.asarray(truth, dtype=np.float64)
    if target_auc is not None:
        pos = noisy_oracle_scores(pos, keys, goal, target_auc, seed)
    return pos, (1.0 - pos) if negatives else np.zeros_like(pos)


class OracleScorer:
    """Answers a robot's cluster sets from the truth of the world set by `prepare` (one episode at a time):
    the truth itself, or with `target_auc` the truth mixed with noise to that quality (neg = 1 - pos)."""

    def __init__(self, session: zenoh.Session, robot: str, radius_m: float = ORACLE_RADIUS_M,
                 negatives: bool = True, camera: CameraModel | None = None, target_auc: float | None = None,
                 seed: int = 0) -> None:
        self.negatives = negatives
        self.target_auc = target_auc
        self.seed = seed
        self.camera = camera
        self.robot = robot
        self.radius_m = radius_m
        self._world: World | None = None
        self._lock = threading.Lock()
        self._seq = 0
        self._publisher = session.declare_publisher(key_expr(robot, Stream.SCORES),
                                                    congestion_control=Stream.SCORES.value.congestion_control)
        self._sub = session.declare_subscriber(key_expr(robot, Stream.CLUSTERS), self._on_clusters)

    def prepare(self, world: World) -> None:
        with self._lock:
            self._world = world

    def _on_clusters(self, sample: zenoh.Sample) -> None:
        try:
            clusters = decode(sample.payload.to_bytes(), Clusters)
        except DecodeError:
            return
        with self._lock:
            world = self._world
            if world is None or clusters.goal_category is None or not clusters.clusters:
                return
            centers = np.array([(c.center_x_m, c.center_y_m) for c in clusters.clusters])
            truth = oracle_scores(world, clusters.goal_category, centers, self.radius_m, self.camera)
            pos, neg = oracle_answer(truth, [c.key for c in clusters.clusters], clusters.goal_category,
                                     self.negatives, self.target_auc, self.seed)
            self._seq += 1
            scores = Scores(robot_id=self.robot, seq=self._seq, stamp_s=time.time(), episode_id=clusters.episode_id,
                            frame_id=clusters.frame_id, goal_category=clusters.goal_category, variant="oracle",
                            set_key=clusters.set_key(),
                            scores=[ClusterScore(key=c.key, pos=float(p), neg=float(n))
                                    for c, p, n in zip(clusters.clusters, pos, neg)])
            self._publisher.put(encode(scores))

    def close(self) -> None:
        self._sub.undeclare()
        self._publisher.undeclare()


class ScoreAudit:
    """Pairs every cluster a method's scorer scored with the ground truth, for the benchmark's report only.

    It only listens, and cheaply: the callbacks keep the raw clusters and scores messages, which are
    decoded after the episode, so that the audit adds next to no work to the services sharing this
    process (inproc). `take` is called when the episode has ended; later messages are not counted.
    """

    def __init__(self, session: zenoh.Session, robot: str, radius_m: float = ORACLE_RADIUS_M,
                 camera: CameraModel | None = None) -> None:
        self.radius_m = radius_m
        self.camera = camera
        self._lock = threading.Lock()
        self._received: list[tuple[type[Clusters] | type[Scores], bytes]] = []
        self._subs = [session.declare_subscriber(key_expr(robot, Stream.CLUSTERS), self._keeper(Clusters)),
                      session.declare_subscriber(key_expr(robot, Stream.SCORES), self._keeper(Scores))]

    def _keeper(self, kind: type[Clusters] | type[Scores]):
        def keep(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            with self._lock:
                self._received.append((kind, payload))
        return keep

    def take(self, world: World, episode_id: str, goal: str) -> list[list[float]]:
        """[truth, pos, neg] per scored cluster of the episode (truth 1: in a goal's room or near a goal)."""
        with self._lock:
            received, self._received = self._received, []
        centres: dict[str, tuple[float, float]] = {}
        scored: dict[str, tuple[float, float]] = {}  # the last score of each cluster key
        for kind, payload in received:
            try:
                message = decode(payload, kind)
            except DecodeError:
                continue  # a malformed message is not the audit's to count
            if message.episode_id != episode_id:
                continue
            if isinstance(message, Clusters):
                centres.update((c.key, (c.center_x_m, c.center_y_m)) for c in message.clusters)
            else:
                scored.update((score.key, (score.pos, score.neg)) for score in message.scores)
        keys = sorted(k for k in scored if k in centres)
        if not keys:
            return []
        truth = oracle_scores(world, goal, np.array([centres[k] for k in keys]), self.radius_m, self.camera)
        return [[float(t), round(scored[k][0], 4), round(scored[k][1], 4)] for t, k in zip(truth, keys)]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
