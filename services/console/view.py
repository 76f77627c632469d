"""What a person watching a search wants to see of one robot, folded from its messages (pure: messages in,
a JSON-able snapshot out). The snapshot is what the console's page draws: the map as a PNG with its
placement, the path so far, the frontiers with their h(f) and the chosen one, the clusters with the
model's pos/neg, the goal sighting, the camera image with its detections, the model's reasoning, and the
planner's counters."""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from shared.geometry import FREE, OCCUPIED, UNKNOWN
from shared.messages import (
    Clusters,
    Detections,
    EpisodeResult,
    EpisodeStatus,
    Frame,
    Frontiers,
    GoalSighting,
    MapSnapshot,
    Scores,
    Subgoal,
    Task,
)

MAX_PATH_POINTS = 5000
RESULT_FIELDS = {"end_reason", "success", "spl", "steps", "path_length_m"}
MIN_PATH_STEP_M = 0.05  # poses closer than this to the last one add nothing to the drawn path
MAP_COLOURS = np.zeros((256, 3), dtype=np.uint8)  # BGR for cv2
MAP_COLOURS[[UNKNOWN, FREE, OCCUPIED]] = [(60, 60, 60), (235, 235, 235), (20, 20, 20)]


def map_png(codes: np.ndarray) -> bytes:
    """A PNG of occupancy codes as people look at maps: north (the world's +y) up, so the rows are flipped."""
    _, data = cv2.imencode(".png", MAP_COLOURS[np.flipud(codes)])
    return data.tobytes()


def _jpeg(rgb: np.ndarray) -> str:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 80])
    return base64.b64encode(data.tobytes()).decode() if ok else ""


@dataclass
class RobotView:
    robot_id: str
    version: int = 0
    episode_id: str | None = None
    goal: str | None = None
    path: list[tuple[float, float]] = field(default_factory=list)
    pose: tuple[float, float, float] | None = None
    map: dict[str, Any] | None = None  # the newest map snapshot, drawn once: what the page gets
    frontiers: Frontiers | None = None
    subgoal: Subgoal | None = None
    clusters: Clusters | None = None
    scores: dict[str, tuple[float, float]] = field(default_factory=dict)
    reasoning: list[str] = field(default_factory=list)
    scores_latency_s: float | None = None
    goal_points: list[list[float]] = field(default_factory=list)
    frame: Frame | None = None
    detections: Detections | None = None
    status: EpisodeStatus | None = None
    result: EpisodeResult | None = None

    # ------------------------------------------------------------------ folding messages in

    def on_task(self, task: Task) -> None:
        self.goal = task.goal_category

    def on_frame(self, frame: Frame) -> None:
        self.frame = frame

    def on_detections(self, detections: Detections) -> None:
        # every frame's detections carry its pose: the path comes from these small messages, so the large
        # frames and maps need decoding only when a snapshot shows them
        self.detections = detections
        pose = detections.pose
        self.pose = (pose.x_m, pose.y_m, pose.yaw_rad)
        last = self.path[-1] if self.path else None
        if last is None or np.hypot(pose.x_m - last[0], pose.y_m - last[1]) >= MIN_PATH_STEP_M:
            self.path.append((pose.x_m, pose.y_m))
            del self.path[:-MAX_PATH_POINTS]

    def on_map(self, snapshot: MapSnapshot) -> None:
        # mapping's picture for people, every few steps and compressed: the grid itself would cost the bus
        # a second copy of its largest stream
        codes = cv2.imdecode(np.frombuffer(snapshot.occupancy_png, np.uint8), cv2.IMREAD_UNCHANGED)
        if codes is None or codes.ndim != 2:
            return
        placed = snapshot.grid.to_spec().window(snapshot.window_row, snapshot.window_col, *codes.shape)
        self.map = {"png": base64.b64encode(map_png(codes)).decode(), "x0_m": placed.origin_x_m,
                    "y0_m": placed.origin_y_m, "cell_m": placed.cell_m, "rows": placed.rows, "cols": placed.cols}

    def on_frontiers(self, frontiers: Frontiers) -> None:
        self.frontiers = frontiers

    def on_subgoal(self, subgoal: Subgoal) -> None:
        self.subgoal = subgoal

    def on_clusters(self, clusters: Clusters) -> None:
        self.clusters = clusters

    def on_scores(self, scores: Scores) -> None:
        self.scores.update({s.key: (s.pos, s.neg) for s in scores.scores})
        if scores.reasonings:
            self.reasoning = list(scores.reasonings)
        self.scores_latency_s = scores.latency_s

    def on_goal(self, sighting: GoalSighting) -> None:
        self.goal_points = [list(p) for p in sighting.points_xy]

    def on_status(self, status: EpisodeStatus) -> None:
        self.status = status

    def on_result(self, result: EpisodeResult) -> None:
        self.result = result

    # ------------------------------------------------------------------ what the page draws

    def snapshot(self, services_alive: list[str]) -> dict[str, Any]:
        return {"robot_id": self.robot_id, "version": self.version, "episode_id": self.episode_id,
                "goal": self.goal, "pose": self.pose, "path": self.path, "map": self.map,
                "frontiers": self._frontiers(), "subgoal": self._subgoal(), "clusters": self._clusters(),
                "goal_points": self.goal_points, "camera": self._camera(), "reasoning": self.reasoning,
                "scores_latency_s": self.scores_latency_s, "status": self._status(),
                "result": self.result.model_dump(include=RESULT_FIELDS) if self.result else None,
                "services_alive": services_alive}

    def _frontiers(self) -> list[dict[str, Any]]:
        if self.frontiers is None:
            return []
        h = {f.id: f.h for f in self.subgoal.frontier_h} if self.subgoal is not None else {}
        return [{"id": f.id, "x_m": f.centroid_x_m, "y_m": f.centroid_y_m, "size_cells": f.size_cells,
                 "h": h.get(f.id)} for f in self.frontiers.frontiers]

    def _subgoal(self) -> dict[str, Any] | None:
        s = self.subgoal
        if s is None:
            return None
        return {"mode": s.mode, "frontier_id": s.frontier_id, "h": s.h, "x_m": s.target_x_m, "y_m": s.target_y_m}

    def _clusters(self) -> list[dict[str, Any]]:
        if self.clusters is None:
            return []
        listed = []
        for c in self.clusters.clusters:
            pos, neg = self.scores.get(c.key, (None, None))
            listed.append({"key": c.key, "labels": c.labels, "x_m": c.center_x_m, "y_m": c.center_y_m, "pos": pos,
                           "neg": neg})
        return listed

    def _camera(self) -> dict[str, Any] | None:
        frame = self.frame
        if frame is None:
            return None
        boxes = []
        if self.detections is not None and self.detections.frame_id == frame.frame_id:
            boxes = [{"label": d.label, "box": d.box_xyxy, "confidence": d.confidence}
                     for d in self.detections.detections]
        return {"jpeg": _jpeg(frame.rgb), "width": frame.camera.width_px, "height": frame.camera.height_px,
                "frame_id": frame.frame_id, "detections": boxes}

    def _status(self) -> dict[str, Any] | None:
        s = self.status
        if s is None:
            return None
        return {"steps": s.steps, "path_length_m": s.path_length_m, "outcome": s.outcome,
                "llm_requests": s.llm_requests, "llm_tokens": s.llm_tokens, "timed_out_steps": s.timed_out_steps}


FOLD = {Task: RobotView.on_task, Frame: RobotView.on_frame, Detections: RobotView.on_detections,
        MapSnapshot: RobotView.on_map, Frontiers: RobotView.on_frontiers, Subgoal: RobotView.on_subgoal,
        Clusters: RobotView.on_clusters, Scores: RobotView.on_scores, GoalSighting: RobotView.on_goal,
        EpisodeStatus: RobotView.on_status, EpisodeResult: RobotView.on_result}


class Views:
    """One view per robot, of its current episode: a message of a new episode starts a new view."""

    def __init__(self, max_robots: int = 64) -> None:
        self.max_robots = max_robots
        self.views: dict[str, RobotView] = {}

    def fold(self, robot: str, message: Any) -> RobotView | None:
        view = self.views.get(robot)
        if view is None and len(self.views) >= self.max_robots:
            return None  # a fleet larger than the console shows; the first robots keep their place
        if view is None or view.episode_id != message.episode_id:
            view = self.views[robot] = RobotView(robot, version=view.version if view else 0,
                                                 episode_id=message.episode_id)
        FOLD[type(message)](view, message)
        view.version += 1
        return view
