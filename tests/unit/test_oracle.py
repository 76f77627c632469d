"""The benchmark's oracle reads the ground truth: clusters in a goal's room or near a goal score 1."""

from __future__ import annotations

import numpy as np

from services.sim.generator import generate_house
from services.sim.world import world_from_house
from shared.oracle import oracle_scores


def test_oracle_marks_clusters_in_the_goal_room_and_none_elsewhere():
    house = generate_house(3)
    world = world_from_house(house)
    goal = next(o for o in house.objects if o.category in ("bed", "toilet", "couch", "tv", "chair"))
    goal_room = house.room(goal.room)
    other_rooms = [r for r in house.rooms if r.id != goal.room and not any(
        o.category == goal.category for o in house.objects_in(r.id))]
    far_room = max(other_rooms, key=lambda r: np.hypot(r.centroid()[0] - goal.center[0], r.centroid()[1] - goal.center[1]))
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
