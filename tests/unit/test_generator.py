"""Generated houses (docs/simulator.md, "Generated houses"): valid, realistic rooms, recognisable by their objects,
and navigable by the 0.18 m robot."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from scipy import ndimage

from services.sim.generator import GOAL_CATEGORIES, GeneratorParams, generate_house
from services.sim.house import House, house_to_dict, wall_segments
from services.sim.house_checks import validate_house
from services.sim.house_plot import draw_house
from services.sim.polygons import points_in_polygon

SEEDS = range(30)
ROBOT_RADIUS_M = 0.18
SUCCESS_RADIUS_M = 1.0
CELL_M = 0.05
DOOR_CLEAR_DEPTH_M = 1.2


@pytest.fixture(scope="module")
def houses() -> list[House]:
    return [generate_house(seed) for seed in SEEDS]


def boxes(house: House) -> np.ndarray:
    """(n, 4) xmin, ymin, xmax, ymax of every object footprint."""
    corners = np.stack([o.footprint() for o in house.objects])
    return np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)


def test_same_seed_gives_the_same_house():
    assert house_to_dict(generate_house(7)) == house_to_dict(generate_house(7))


def test_different_seeds_give_different_houses():
    layouts = {str(house_to_dict(generate_house(seed))["rooms"]) for seed in range(5)}
    assert len(layouts) == 5


def test_name_defaults_to_the_seed_and_can_be_set():
    assert generate_house(2).name == "gen-2"
    assert generate_house(2, name="kitchen-test").name == "kitchen-test"


def test_every_house_validates_and_has_a_room_count_in_range(houses):
    lo, hi = GeneratorParams().room_count_range
    for house in houses:
        validate_house(house)
        assert lo <= len(house.rooms) <= hi, house.name


def test_room_count_beyond_the_room_types_is_refused():
    with pytest.raises(ValueError, match="allow 13 rooms at most"):
        GeneratorParams(room_count_range=(6, 14))


def test_every_house_has_the_core_room_types(houses):
    for house in houses:
        types = Counter(r.type for r in house.rooms)
        assert types["living room"] == 1 and types["kitchen"] == 1, house.name
        assert 1 <= types["bathroom"] <= 3 and 1 <= types["bedroom"] <= 4, house.name


def test_rooms_tile_a_footprint_of_realistic_size(houses):
    params = GeneratorParams()
    for house in houses:
        xmin, ymin, xmax, ymax = house.bounds()
        long_m, short_m = max(xmax - xmin, ymax - ymin), min(xmax - xmin, ymax - ymin)
        (long_lo, long_hi), (short_lo, short_hi) = params.footprint_long_range_m, params.footprint_short_range_m
        assert long_lo <= long_m <= long_hi and short_lo <= short_m <= short_hi, house.name
        assert sum(r.area_m2 for r in house.rooms) == pytest.approx((xmax - xmin) * (ymax - ymin))
        rects = np.array([[*r.vertices().min(axis=0), *r.vertices().max(axis=0)] for r in house.rooms])
        for i in range(len(rects)):
            for j in range(i + 1, len(rects)):
                overlap_x = min(rects[i, 2], rects[j, 2]) - max(rects[i, 0], rects[j, 0])
                overlap_y = min(rects[i, 3], rects[j, 3]) - max(rects[i, 1], rects[j, 1])
                assert overlap_x <= 1e-9 or overlap_y <= 1e-9, (house.name, i, j)


def test_rooms_other_than_hallways_are_at_least_2_5_m_wide(houses):
    for house in houses:
        for room in house.rooms:
            if room.type != "hallway":
                extent = room.vertices().max(axis=0) - room.vertices().min(axis=0)
                assert extent.min() >= 2.5 - 1e-9, (house.name, room.id)


def test_bathrooms_are_smaller_than_the_living_room(houses):
    for house in houses:
        living = next(r for r in house.rooms if r.type == "living room")
        for room in house.rooms:
            if room.type == "bathroom":
                assert room.area_m2 < living.area_m2, house.name


def test_doors_are_about_a_metre_wide_and_clear_of_corners(houses):
    for house in houses:
        for door in house.doors:
            assert 0.9 - 1e-9 <= door.width_m <= 1.0 + 1e-9
            seg = np.asarray(door.segment)
            for room_id in door.rooms:
                verts = house.room(room_id).vertices()
                dist = np.hypot(*(verts[:, None, :] - seg[None, :, :]).transpose(2, 0, 1))
                assert dist.min() >= 0.3 - 1e-9, (house.name, door)


def test_doors_form_a_spanning_tree_plus_at_most_one_extra(houses):
    for house in houses:
        assert len(house.rooms) - 1 <= len(house.doors) <= len(house.rooms), house.name


def test_bathrooms_usually_have_exactly_one_door(houses):
    doors_per_bathroom = [sum(r.id in d.rooms for d in h.doors) for h in houses for r in h.rooms
                          if r.type == "bathroom"]
    assert np.mean(np.array(doors_per_bathroom) == 1) >= 0.85


def test_toilets_are_in_bathrooms_and_beds_in_bedrooms(houses):
    for house in houses:
        types = {r.id: r.type for r in house.rooms}
        for obj in house.objects:
            if obj.category == "toilet":
                assert types[obj.room] == "bathroom", house.name
            if obj.category == "bed":
                assert types[obj.room] == "bedroom", house.name


def test_every_bathroom_has_a_toilet_and_every_bedroom_a_bed(houses):
    for house in houses:
        for room in house.rooms:
            cats = {o.category for o in house.objects_in(room.id)}
            if room.type == "bathroom":
                assert "toilet" in cats, (house.name, room.id)
            if room.type == "bedroom":
                assert "bed" in cats, (house.name, room.id)


def test_couch_and_tv_live_mostly_in_living_rooms(houses):
    # a house has one living room and up to four bedrooms, some with a tv, so tvs are less one-sided
    for category, share in (("couch", 0.7), ("tv", 0.5)):
        rooms = [h.room(o.room).type for h in houses for o in h.objects if o.category == category]
        assert Counter(rooms)["living room"] / len(rooms) >= share, category


def test_chairs_and_plants_live_in_their_typical_rooms(houses):
    typical = {"chair": {"dining room", "office", "kitchen", "bedroom", "living room"},
               "potted plant": {"living room", "dining room", "hallway", "office"}}
    for category, rooms in typical.items():
        found = [h.room(o.room).type for h in houses for o in h.objects if o.category == category]
        assert np.mean([t in rooms for t in found]) >= 0.85, category


def test_every_goal_category_appears_in_most_houses(houses):
    for category in GOAL_CATEGORIES:
        share = np.mean([category in h.categories() for h in houses])
        assert share >= 0.8, (category, share)


def test_object_sizes_are_realistic(houses):
    expected_m = {"bed": (1.8, 2.3, 0.5, 0.7), "toilet": (0.6, 0.8, 0.65, 0.85),
                  "refrigerator": (0.6, 0.9, 1.6, 2.0), "couch": (1.6, 2.5, 0.7, 0.95)}
    for house in houses:
        for obj in house.objects:
            if obj.category in expected_m:
                lo, hi, h_lo, h_hi = expected_m[obj.category]
                assert lo <= max(obj.size) <= hi and h_lo <= obj.height <= h_hi, (house.name, obj)


def test_objects_lie_fully_inside_their_rooms(houses):
    for house in houses:
        for obj in house.objects:
            inside = points_in_polygon(obj.footprint(), house.room(obj.room).vertices())
            assert inside.all(), (house.name, obj.id)


def test_no_two_objects_overlap(houses):
    for house in houses:
        b = boxes(house)
        gap_x = np.maximum(b[:, None, 0], b[None, :, 0]) - np.minimum(b[:, None, 2], b[None, :, 2])
        gap_y = np.maximum(b[:, None, 1], b[None, :, 1]) - np.minimum(b[:, None, 3], b[None, :, 3])
        gap = np.maximum(gap_x, gap_y)
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= 0.1 - 2e-3, house.name  # 0.1 m margin, up to millimetre rounding


def test_door_clear_zones_are_free_of_objects(houses):
    for house in houses:
        b = boxes(house)
        for door in house.doors:
            (x0, y0), (x1, y1) = door.segment
            if x0 == x1:
                zone = (x0 - DOOR_CLEAR_DEPTH_M, min(y0, y1), x0 + DOOR_CLEAR_DEPTH_M, max(y0, y1))
            else:
                zone = (min(x0, x1), y0 - DOOR_CLEAR_DEPTH_M, max(x0, x1), y0 + DOOR_CLEAR_DEPTH_M)
            eps = 1e-6  # touching the zone's edge is fine
            hit = ((b[:, 0] < zone[2] - eps) & (b[:, 2] > zone[0] + eps)
                   & (b[:, 1] < zone[3] - eps) & (b[:, 3] > zone[1] + eps))
            assert not hit.any(), (house.name, door)


def free_space(house: House) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[float, float]]:
    """Cells where the robot's centre fits (walls with door gaps and objects as obstacles)."""
    xmin, ymin, xmax, ymax = house.bounds()
    origin = (xmin - 0.5, ymin - 0.5)
    cols, rows = int((xmax - xmin + 1.0) / CELL_M), int((ymax - ymin + 1.0) / CELL_M)
    xs = origin[0] + (np.arange(cols) + 0.5) * CELL_M
    ys = origin[1] + (np.arange(rows) + 0.5) * CELL_M
    cx, cy = np.meshgrid(xs, ys)
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    inside = np.zeros(rows * cols, dtype=bool)
    for room in house.rooms:
        inside |= points_in_polygon(centres, room.vertices())
    obstacle = ~inside.reshape(rows, cols)
    for a, b in wall_segments(house):
        steps = int(np.ceil(np.hypot(*(b - a)) / (CELL_M / 4))) + 1
        pts = a[None, :] + np.linspace(0, 1, steps)[:, None] * (b - a)[None, :]
        rows_hit = ((pts[:, 1] - origin[1]) // CELL_M).astype(int)
        cols_hit = ((pts[:, 0] - origin[0]) // CELL_M).astype(int)
        obstacle[rows_hit, cols_hit] = True
    for box in boxes(house):
        c0, c1 = np.searchsorted(xs, box[0]), np.searchsorted(xs, box[2])
        r0, r1 = np.searchsorted(ys, box[1]), np.searchsorted(ys, box[3])
        obstacle[r0:r1, c0:c1] = True
    clearance = ndimage.distance_transform_edt(~obstacle) * CELL_M
    return clearance > ROBOT_RADIUS_M + CELL_M, xs, ys, origin


def test_robot_can_reach_every_room_and_come_near_every_object(houses):
    for house in houses[:12]:
        free, xs, ys, _ = free_space(house)
        labels, _ = ndimage.label(free)
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        main = labels == int(np.argmax(sizes))
        cx, cy = np.meshgrid(xs, ys)
        for room in house.rooms:
            in_room = points_in_polygon(np.stack([cx[main], cy[main]], axis=1), room.vertices())
            assert in_room.any(), (house.name, room.id)
        for obj, box in zip(house.objects, boxes(house)):
            dx = np.maximum(np.maximum(box[0] - cx, cx - box[2]), 0.0)
            dy = np.maximum(np.maximum(box[1] - cy, cy - box[3]), 0.0)
            near = np.hypot(dx, dy) <= SUCCESS_RADIUS_M - 0.1
            assert (near & main).any(), (house.name, obj.id, obj.category)


def test_draw_house_writes_a_png(tmp_path, houses):
    out = draw_house(houses[0], tmp_path / "house.png", trajectory_xy=[[1.0, 1.0], [2.0, 1.5], [3.0, 3.0]],
                     start=(1.0, 1.0, 0.3), goal_category="toilet", title="seed 0")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_wall_segments_leave_a_gap_at_every_door(houses):
    house = houses[0]
    walls = wall_segments(house)
    for door in house.doors:
        mid = np.asarray(door.midpoint())
        for a, b in walls:
            u = b - a
            t = np.clip(np.dot(mid - a, u) / np.dot(u, u), 0.0, 1.0)
            assert np.hypot(*(a + t * u - mid)) > 0.4, door
