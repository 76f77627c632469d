"""The console's view of a robot (services/console/view.py): messages folded into what the page draws."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np

from services.console.view import MIN_PATH_STEP_M, Views
from shared.geometry import FREE, OCCUPIED, CameraModel, Pose2D
from shared.messages import (
    CameraInfo,
    ClusterInfo,
    Clusters,
    ClusterScore,
    Detection,
    Detections,
    Frame,
    FrontierH,
    FrontierInfo,
    Frontiers,
    GridInfo,
    MapSnapshot,
    Scores,
    Subgoal,
    Task,
    WirePose,
)

E = {"robot_id": "r1", "seq": 1, "stamp_s": 0.0}


def _grid(episode: str) -> MapSnapshot:
    occupancy = np.full((4, 6), FREE, np.uint8)
    occupancy[0, :] = OCCUPIED  # the bottom row of cells (lowest y)
    _, png = cv2.imencode(".png", occupancy)
    _, semantic = cv2.imencode(".png", np.zeros((4, 6), np.uint16))
    return MapSnapshot(**E, episode_id=episode, frame_id=0,
                       grid=GridInfo(origin_x_m=-1.0, origin_y_m=-2.0, cell_m=0.5, rows=10, cols=10), window_row=2,
                       window_col=1, occupancy_png=png.tobytes(), semantic_labels=[], semantic_png=semantic.tobytes(),
                       instances=[])


def test_a_view_joins_frontiers_with_their_h_and_clusters_with_their_scores():
    views = Views()
    views.fold("r1", Task(**E, episode_id="e1", goal_category="bed", max_steps=10))
    views.fold("r1", Frontiers(**E, episode_id="e1", frame_id=3, goal_sighted=False, frontiers=[
        FrontierInfo(id=i, centroid_x_m=float(i), centroid_y_m=0.0, size_cells=9, cells=np.zeros((1, 2), np.int32))
        for i in range(3)]))
    views.fold("r1", Subgoal(**E, episode_id="e1", frame_id=3, mode="explore", target_x_m=1.0, target_y_m=0.0,
                             frontier_id=1, h=5.0, frontier_count=3,
                             frontier_h=[FrontierH(id=0, h=-2.0), FrontierH(id=1, h=5.0)]))
    views.fold("r1", Clusters(**E, episode_id="e1", frame_id=3, goal_category="bed", threshold_m=3.0, clusters=[
        ClusterInfo(id=0, key="pillow", labels=["pillow"], center_x_m=1.0, center_y_m=1.0, instance_count=1),
        ClusterInfo(id=1, key="oven", labels=["oven"], center_x_m=4.0, center_y_m=1.0, instance_count=1)]))
    views.fold("r1", Scores(**E, episode_id="e1", frame_id=3, goal_category="bed", variant="lfg", set_key="k",
                            scores=[ClusterScore(key="pillow", pos=0.9, neg=0.1)], reasonings=["pillows lie on beds"]))
    snapshot = views.views["r1"].snapshot(["planner"])
    json.dumps(snapshot)  # what the page receives
    assert [f["h"] for f in snapshot["frontiers"]] == [-2.0, 5.0, None]  # #2 unreachable: no h
    assert snapshot["subgoal"]["frontier_id"] == 1 and snapshot["goal"] == "bed"
    assert [(c["labels"], c["pos"]) for c in snapshot["clusters"]] == [(["pillow"], 0.9), (["oven"], None)]
    assert snapshot["reasoning"] == ["pillows lie on beds"] and snapshot["services_alive"] == ["planner"]


def test_the_map_is_placed_where_its_window_lies_north_up_and_the_path_skips_standstill():
    views = Views()
    for x in (0.0, 0.01, 0.2, 0.2 + 1.5 * MIN_PATH_STEP_M):  # every frame's detections carry its pose
        views.fold("r1", Detections(**E, episode_id="e1", frame_id=0, pose=WirePose.of(Pose2D(x, 0.0, 0.0)),
                                    detections=[]))
    views.fold("r1", _grid("e1"))
    snapshot = views.views["r1"].snapshot([])
    assert snapshot["path"] == [(0.0, 0.0), (0.2, 0.0), (0.2 + 1.5 * MIN_PATH_STEP_M, 0.0)]
    m = snapshot["map"]
    assert (m["x0_m"], m["y0_m"], m["rows"], m["cols"]) == (-0.5, -1.0, 4, 6)
    image = cv2.imdecode(np.frombuffer(base64.b64decode(m["png"]), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (4, 6, 3) and image[-1].max() < 50 and image[0].min() > 200  # lowest y at the bottom


def test_a_new_episode_starts_a_new_view_and_detections_show_only_on_their_frame():
    views = Views()
    camera = CameraInfo.of(CameraModel(width_px=16, height_px=12))
    frame = Frame(**E, episode_id="e1", frame_id=4, step=4, pose=WirePose.of(Pose2D(0, 0, 0)), camera=camera,
                  rgb=np.zeros((12, 16, 3), np.uint8), depth=np.ones((12, 16), np.float32))
    chair = Detection(label="chair", box_xyxy=[1, 1, 4, 4], mask_px=16, x_m=1.0, y_m=0.0, depth_m=1.0, confidence=0.8)
    views.fold("r1", frame)
    views.fold("r1", Detections(**E, episode_id="e1", frame_id=3, pose=frame.pose, detections=[chair]))
    assert views.views["r1"].snapshot([])["camera"]["detections"] == []
    views.fold("r1", Detections(**E, episode_id="e1", frame_id=4, pose=frame.pose, detections=[chair]))
    assert views.views["r1"].snapshot([])["camera"]["detections"][0]["label"] == "chair"
    version = views.views["r1"].version
    views.fold("r1", _grid("e2"))
    fresh = views.views["r1"]
    assert fresh.episode_id == "e2" and fresh.frame is None and fresh.version == version + 1


def test_a_fleet_beyond_the_limit_keeps_the_first_robots():
    views = Views(max_robots=2)
    for robot in ("a", "b", "c"):
        views.fold(robot, _grid("e"))
    assert sorted(views.views) == ["a", "b"]
