"""The benchmark's oracle reads the ground truth: clusters in a goal's room or near a goal score 1; its audit
pairs the scores a scorer published with that truth."""

from __future__ import annotations

import time

import cv2
import numpy as np

from lab.oracle import ScoreAudit, goal_points, oracle_scores
from lab.stack import free_port
from services.sim.generator import generate_house
from services.sim.world import FLOOR_ID, WALL_ID, world_from_house
from shared.bus import open_router, open_session
from shared.geometry import CameraModel
from shared.keys import Stream, key_expr
from shared.messages import ClusterInfo, Clusters, ClusterScore, Scores, encode


def test_oracle_marks_clusters_in_the_goal_room_and_none_elsewhere():
    house = generate_house(3)
    world = world_from_house(house)
    goal = next(o for o in house.objects if o.category in ("bed", "toilet", "couch", "tv", "chair"))
    goal_room = house.room(goal.room)
    other_rooms = [r for r in house.rooms if r.id != goal.room and not any(
        o.category == goal.category for o in house.objects_in(r.id))]
    far_room = max(other_rooms,
                   key=lambda r: np.hypot(r.centroid()[0] - goal.center[0], r.centroid()[1] - goal.center[1]))
    centers = np.array([goal_room.centroid(), far_room.centroid()])
    pos = oracle_scores(world, goal.category, centers, radius_m=1.0)
    assert pos.tolist() == [1.0, 0.0]


def test_oracle_without_rooms_uses_distance_and_a_missing_goal_scores_nothing():
    house = generate_house(5)
    world = world_from_house(house)
    world.room_of_cell[:] = -1  # as on a Gibson map
    goal = house.objects[0]
    near = np.array([[goal.center[0] + 0.5, goal.center[1]]])
    assert oracle_scores(world, goal.category, near, radius_m=1.0).tolist() == [1.0]
    assert oracle_scores(world, "no such thing", near).tolist() == [0.0]


def test_goal_points_lie_on_the_goal_instances_and_none_for_a_missing_category():
    house = generate_house(5)
    world = world_from_house(house)
    goal = house.objects[0]
    points = goal_points(world, goal.category)
    assert points.shape[1] == 2 and len(points) == int(world.category_mask(goal.category).sum())
    rows, cols = world.grid.world_to_cell(points[:, 0], points[:, 1])
    assert world.category_mask(goal.category)[rows, cols].all()
    assert goal_points(world, "no such thing").shape == (0, 2)


def test_oracle_with_the_camera_ignores_a_goal_no_robot_can_see():
    world = world_from_house(generate_house(5))
    world.room_of_cell[:] = -1  # as on a Gibson map
    goal = next(o for o in world.instances.values() if o.category in ("bed", "toilet", "couch", "tv", "chair"))
    for other in world.instances.values():  # keep it the only instance of its category
        if other.category == goal.category and other.id != goal.id:
            world.surface[world.surface == other.id] = WALL_ID
    footprint = world.surface == goal.id
    ring = cv2.dilate(footprint.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool) & ~footprint
    world.surface[ring] = WALL_ID  # brick it in
    world.navigable[world.surface != FLOOR_ID] = False
    rows, cols = np.nonzero(footprint)
    x, y = world.grid.cell_to_world(rows.mean(), cols.mean())
    near = np.array([[x + 0.5, y]])
    assert oracle_scores(world, goal.category, near, radius_m=1.0).tolist() == [1.0]
    assert oracle_scores(world, goal.category, near, radius_m=1.0, camera=CameraModel()).tolist() == [0.0]


def _clusters_message(episode: str, goal: str, centres: dict[str, tuple[float, float]]) -> Clusters:
    infos = [ClusterInfo(id=i, key=key, labels=key.split(", "), center_x_m=x, center_y_m=y, instance_count=1)
             for i, (key, (x, y)) in enumerate(centres.items())]
    return Clusters(robot_id="r1", seq=1, stamp_s=time.time(), episode_id=episode, frame_id=1, goal_category=goal,
                    threshold_m=3.0, clusters=infos)


def _scores_message(episode: str, goal: str, scores: dict[str, tuple[float, float]]) -> Scores:
    return Scores(robot_id="r1", seq=1, stamp_s=time.time(), episode_id=episode, frame_id=1, goal_category=goal,
                  variant="lfg", set_key="s",
                  scores=[ClusterScore(key=k, pos=p, neg=n) for k, (p, n) in scores.items()])


def test_score_audit_pairs_each_clusters_last_score_with_the_truth_of_its_episode():
    house = generate_house(5)
    world = world_from_house(house)
    world.room_of_cell[:] = -1  # distance decides, as on a Gibson map
    goal = house.objects[0]
    near, far = (goal.center[0] + 0.5, goal.center[1]), (goal.center[0] + 40.0, goal.center[1])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    client = open_session([endpoint], timeout_s=10)
    try:
        audit = ScoreAudit(client, "r1", radius_m=1.0)
        publish = {stream: client.declare_publisher(key_expr("r1", stream)) for stream in (Stream.CLUSTERS,
                                                                                             Stream.SCORES)}
        publish[Stream.CLUSTERS].put(b"\x00not msgpack")  # ignored, like any malformed message
        publish[Stream.CLUSTERS].put(encode(_clusters_message("e1", goal.category, {"bed": near, "sink": far,
                                                                                      "unscored": far})))
        publish[Stream.SCORES].put(encode(_scores_message("e1", goal.category, {"bed": (0.1, 0.9), "sink": (0.2, 0)})))
        publish[Stream.SCORES].put(encode(_scores_message("e1", goal.category, {"bed": (0.7, 0.1)})))  # the last counts
        publish[Stream.SCORES].put(encode(_scores_message("e0", goal.category, {"bed": (1.0, 0.0)})))  # another episode
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(audit._received) < 5:
            time.sleep(0.05)
        assert audit.take(world, "e1", goal.category) == [[1.0, 0.7, 0.1], [0.0, 0.2, 0.0]]
        assert audit.take(world, "e1", goal.category) == []  # taken once; and e0's late scores were dropped
        assert audit.take(world, "e0", goal.category) == []
        audit.close()
    finally:
        client.close()
        router.close()
