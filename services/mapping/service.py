"""Mapping shell: frames and detections in; grid, frontiers, clusters and goal sightings out.

Per frame it waits (bounded) for that frame's detections, then integrates both and publishes, in
this order, the goal sighting (if any), the clusters, the occupancy grid window and the frontiers;
the frontiers message comes last and says whether a sighting preceded it, so the planner knows
when a step's inputs are complete.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from prometheus_client import Counter, Histogram

from services.mapping.clusters import cluster_instances
from services.mapping.episode_map import EpisodeMap, SavedMapError, load_map, save_map
from services.mapping.frontiers import extract_frontiers
from services.mapping.grid import OccupancyGrid, grid_spec_around
from services.mapping.instances import InstanceMap
from shared.bus import EarlyInputs
from shared.config import MappingSettings
from shared.geometry import CameraModel, Pose2D
from shared.keys import Stream
from shared.messages import (
    ClusterInfo,
    Clusters,
    Detections,
    Frame,
    FrontierInfo,
    Frontiers,
    GoalSighting,
    GridInfo,
    InstanceInfo,
    MapGrid,
    MapSnapshot,
    Task,
    WirePose,
)
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)

MAX_GOAL_POINTS = 64
MAX_CLUSTERS = 128
EARLY_DETECTIONS_EPISODES = 4  # episodes whose detections may wait for their first frame


@dataclass
class _PendingFrame:
    frame: Frame
    arrived_s: float


class MappingService(ServiceShell):
    name = "mapping"

    def __init__(self, settings: MappingSettings) -> None:
        self.settings = settings
        self.map: EpisodeMap | None = None
        # the messages of the last mapped frame, sent again when the sim sends that frame again (lockstep: an
        # answer to them was lost, e.g. the planner restarted), so the step need not be mapped twice
        self.last_step: tuple[str, int, list[tuple[Stream, type, dict[str, Any]]]] | None = None
        self.goals: dict[str, str] = {}
        self.finished: set[str] = set()
        self.frames: dict[int, _PendingFrame] = {}
        self.detections: dict[int, Detections] = {}
        # detections can overtake the first frame of their episode: perception answers within milliseconds,
        # and the router forwards the large frame to mapping on its own; they wait here for it
        self.early_detections: EarlyInputs[Detections] = EarlyInputs(EARLY_DETECTIONS_EPISODES)
        self.timing_s = {"integrate": 0.0, "frontiers": 0.0, "clusters": 0.0, "publish": 0.0, "save": 0.0}
        self.processed = 0
        self.last_counts: dict[str, Any] = {}

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.step_seconds = Histogram("lfg_mapping_step_seconds", "Mapping time per frame", registry=ctx.registry)
        self.missing_detections = Counter("lfg_mapping_frames_without_detections_total",
                                          "Frames mapped without their detections (timeout)", registry=ctx.registry)
        self.stale = Counter("lfg_mapping_stale_inputs_total", "Inputs of a finished episode", registry=ctx.registry)
        self.resent = Counter("lfg_mapping_resent_steps_total", "Frames the sim sent again, answered with the "
                              "messages already made for them", registry=ctx.registry)
        self.early = Counter("lfg_mapping_early_detections_total",
                             "Detections that came before the first frame of their episode", registry=ctx.registry)
        self.resumed = Counter("lfg_mapping_resumed_maps_total", "Episode maps taken up from LFG_MAPPING_STATE_PATH "
                               "at start", registry=ctx.registry)
        self._resume()
        ctx.subscribe(Stream.TASK, self.on_task)
        ctx.subscribe(Stream.FRAME, self.on_frame)
        ctx.subscribe(Stream.DETECTIONS, self.on_detections)

    # ------------------------------------------------------------------ surviving a restart

    def _resume(self) -> None:
        """At start: go on with the map a mapping before this one was building (LFG_MAPPING_STATE_PATH)."""
        path = self.settings.state_path
        if path is None or not path.is_file():
            return
        cells_per_side = grid_spec_around(0.0, 0.0, self.settings.map_size_m, self.settings.cell_m).rows
        try:
            self.map = load_map(path, merge_radius_m=self.settings.merge_radius_m, cell_m=self.settings.cell_m,
                                cells_per_side=cells_per_side)
        except SavedMapError as exc:
            log.warning("saved map not resumed", extra={"path": str(path), "detail": str(exc)[:300]})
            path.unlink(missing_ok=True)
            return
        # the last frame mapped may come again (its answers died with the process): it is mapped again, with
        # its detections
        self.map.last_frame_id -= 1
        self.resumed.inc()
        self.last_counts = {"explored_fraction": round(self.map.grid.explored_fraction(), 4),
                            "instances": len(self.map.instances)}
        log.info("map resumed", extra={"episode_id": self.map.episode_id, "steps": self.map.steps})

    def _save(self) -> None:
        if self.settings.state_path is not None and self.map is not None:
            save_map(self.map, self.settings.state_path)

    # ------------------------------------------------------------------ inputs

    def on_task(self, task: Task) -> None:
        self.goals[task.episode_id] = task.goal_category
        if self.map and self.map.episode_id == task.episode_id:
            self.map.goal = task.goal_category

    def _current(self, episode_id: str, pose: Pose2D | None) -> EpisodeMap | None:
        if self.map and self.map.episode_id == episode_id:
            return self.map
        if episode_id in self.finished or pose is None:
            self.stale.inc()
            return None
        if self.map:
            self.finished.add(self.map.episode_id)
        spec = grid_spec_around(pose.x_m, pose.y_m, self.settings.map_size_m, self.settings.cell_m)
        self.map = EpisodeMap(episode_id, OccupancyGrid(spec), InstanceMap(self.settings.merge_radius_m),
                              known_box=(spec.rows, 0, spec.cols, 0), goal=self.goals.get(episode_id))
        self.frames.clear()
        self.detections = {d.frame_id: d for d in self.early_detections.take(episode_id)}
        log.info("new episode map", extra={"episode_id": episode_id, "goal": self.map.goal})
        return self.map

    def on_frame(self, frame: Frame) -> None:
        if self._current(frame.episode_id, frame.pose.to_pose()) is None:
            return
        if self.last_step is not None and self.last_step[:2] == (frame.episode_id, frame.frame_id):
            self.resent.inc()
            for stream, message_type, fields in self.last_step[2]:
                self.ctx.publish(stream, message_type, **fields)
            return
        # a frame sent again while it waits for its detections keeps its first arrival: the wait stays bounded
        self.frames.setdefault(frame.frame_id, _PendingFrame(frame, time.monotonic()))
        self._process_ready()

    def on_detections(self, detections: Detections) -> None:
        if detections.episode_id in self.finished:
            self.stale.inc()
            return
        if self.map is None or detections.episode_id != self.map.episode_id:
            self.early.inc()
            self.early_detections.keep(detections.episode_id, detections)
            return
        if detections.frame_id <= self.map.last_frame_id:
            self.stale.inc()  # its frame was already mapped (it waited too long): nothing to join it with
            return
        self.detections[detections.frame_id] = detections
        self._process_ready()

    def tick(self, now_s: float) -> None:
        for frame_id in sorted(self.frames):
            if now_s - self.frames[frame_id].arrived_s > self.settings.detections_wait_s:
                self.missing_detections.inc()
                self._process(self.frames.pop(frame_id).frame, None)

    def _process_ready(self) -> None:
        for frame_id in sorted(set(self.frames) & set(self.detections)):
            self._process(self.frames.pop(frame_id).frame, self.detections.pop(frame_id))

    # ------------------------------------------------------------------ core

    def _process(self, frame: Frame, detections: Detections | None) -> None:
        m = self.map
        if m is None:
            return
        started = time.perf_counter()
        pose = frame.pose.to_pose()
        camera = frame.camera.to_camera()
        m.grid.integrate(frame.depth, pose, camera, self.settings.obstacle_min_height_m,
                         self.settings.obstacle_max_height_m)
        self._grow_known_box(pose, camera)
        if detections is not None:
            m.instances.update([(d.label, d.x_m, d.y_m, d.confidence) for d in detections.detections],
                               step=frame.frame_id)
        m.steps += 1
        m.last_frame_id = max(m.last_frame_id, frame.frame_id)
        t_integrated = time.perf_counter()
        frontiers = extract_frontiers(m.grid.cells, m.grid.spec, min_size_cells=self.settings.min_frontier_cells)
        t_frontiers = time.perf_counter()
        instances = m.instances.instances()
        clusters = cluster_instances(instances, threshold_m=self.settings.cluster_threshold_m,
                                     linkage=self.settings.cluster_linkage)[:MAX_CLUSTERS]
        t_clusters = time.perf_counter()
        self._publish(frame, pose, frontiers, clusters, instances, without_detections=detections is None)
        t_published = time.perf_counter()
        self._save()
        t_done = time.perf_counter()
        for stage, seconds in (("integrate", t_integrated - started), ("frontiers", t_frontiers - t_integrated),
                               ("clusters", t_clusters - t_frontiers), ("publish", t_published - t_clusters),
                               ("save", t_done - t_published)):
            self.timing_s[stage] += seconds
        self.processed += 1
        self.step_seconds.observe(t_done - started)
        self.last_counts = {"frame_id": frame.frame_id, "frontiers": len(frontiers), "clusters": len(clusters),
                            "instances": len(instances), "explored_fraction": round(m.grid.explored_fraction(), 4)}

    def _grow_known_box(self, pose: Pose2D, camera: CameraModel) -> None:
        """Cells can only become known within sensor range of the pose: grow the box by that much."""
        m = self.map
        spec = m.grid.spec
        reach = int(math.ceil((camera.max_depth_m + 0.5) / spec.cell_m))
        row, col = spec.world_to_cell(pose.x_m, pose.y_m)
        r0, r1, c0, c1 = m.known_box
        m.known_box = (max(0, min(r0, int(row) - reach)), min(spec.rows, max(r1, int(row) + reach + 1)),
                       max(0, min(c0, int(col) - reach)), min(spec.cols, max(c1, int(col) + reach + 1)))

    def _publish(self, frame: Frame, pose: Pose2D, frontiers: list, clusters: list, instances: list, *,
                 without_detections: bool = False) -> None:
        m = self.map
        sent: list[tuple[Stream, type, dict[str, Any]]] = []
        self.last_step = (m.episode_id, frame.frame_id, sent)

        def publish(stream: Stream, message_type: type, **fields: Any) -> None:
            sent.append((stream, message_type, fields))
            self.ctx.publish(stream, message_type, **fields)

        common = {"episode_id": m.episode_id, "frame_id": frame.frame_id}
        goal_points = []
        if m.goal:
            goal_points = [[float(i.x_m), float(i.y_m)] for i in instances
                           if i.label == m.goal and i.sightings >= self.settings.min_goal_sightings]
            if goal_points:
                publish(Stream.GOAL_SIGHTING, GoalSighting, category=m.goal,
                        points_xy=goal_points[:MAX_GOAL_POINTS], **common)
        publish(Stream.CLUSTERS, Clusters, goal_category=m.goal, threshold_m=self.settings.cluster_threshold_m,
                clusters=[ClusterInfo(id=c.id, key=c.key, labels=list(c.labels), center_x_m=float(c.center_xy[0]),
                                      center_y_m=float(c.center_xy[1]), instance_count=len(c.instance_ids))
                          for c in clusters], **common)
        r0, r1, c0, c1 = m.known_box
        publish(Stream.MAP_GRID, MapGrid, pose=WirePose.of(pose), grid=GridInfo.of(m.grid.spec), window_row=r0,
                window_col=c0, occupancy=np.ascontiguousarray(m.grid.cells[r0:r1, c0:c1]),
                without_detections=without_detections, **common)
        publish(Stream.FRONTIERS, Frontiers, goal_sighted=bool(goal_points),
                frontiers=[FrontierInfo(id=f.id, centroid_x_m=float(f.centroid_xy[0]),
                                        centroid_y_m=float(f.centroid_xy[1]), size_cells=int(f.size_cells),
                                        cells=np.ascontiguousarray(f.cells, dtype=np.int32))
                           for f in frontiers], **common)
        if (m.steps - 1) % self.settings.snapshot_every_steps == 0:
            self._publish_snapshot(frame.frame_id, instances)

    def _publish_snapshot(self, frame_id: int, instances: list) -> None:
        m = self.map
        r0, r1, c0, c1 = m.known_box
        window = m.grid.cells[r0:r1, c0:c1]
        labels = sorted({i.label for i in instances})
        semantic = np.zeros(window.shape, dtype=np.uint16)
        spec = m.grid.spec
        for inst in instances:  # a small disc per instance: the snapshot is for people, not for planning
            row, col = spec.world_to_cell(inst.x_m, inst.y_m)
            cv2.circle(semantic, (int(col) - c0, int(row) - r0), 3, labels.index(inst.label) + 1, -1)
        ok_occ, occ_png = cv2.imencode(".png", window)
        ok_sem, sem_png = cv2.imencode(".png", semantic)
        if not (ok_occ and ok_sem):
            return
        self.ctx.publish(Stream.MAP_SNAPSHOT, MapSnapshot, episode_id=m.episode_id, frame_id=frame_id,
                         grid=GridInfo.of(spec), window_row=r0, window_col=c0, occupancy_png=occ_png.tobytes(),
                         semantic_labels=labels, semantic_png=sem_png.tobytes(),
                         instances=[InstanceInfo(id=i.id, label=i.label, x_m=float(i.x_m), y_m=float(i.y_m),
                                                 sightings=int(i.sightings)) for i in instances[:4096]])

    def state(self) -> dict[str, Any]:
        m = self.map
        per_step = {k: round(1000 * v / max(1, self.processed), 3) for k, v in self.timing_s.items()}
        return {"service": self.name, "episode_id": m.episode_id if m else None, "goal": m.goal if m else None,
                "steps": m.steps if m else 0, "pending_frames": len(self.frames), "stage_ms_mean": per_step,
                "processed": self.processed, **self.last_counts}
