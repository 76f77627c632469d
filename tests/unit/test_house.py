"""The `lfg-house/1` format: round trips, and validation naming the first problem."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from services.sim.generator import generate_house
from services.sim.house import (
    HOUSE_FORMAT,
    Door,
    EpisodeSpec,
    House,
    HouseObject,
    Room,
    episodes_path_for,
    house_from_dict,
    house_to_dict,
    load_episodes,
    load_house,
    save_episodes,
    save_house,
)
from services.sim.house_checks import EpisodeFormatError, HouseFormatError, validate_house
from services.sim.polygons import oriented_rectangle, points_in_polygon, polygon_self_intersections, segment_on_outline


def two_room_house() -> House:
    """Two 4 x 3 m rooms side by side, a door in the wall x = 4 between y = 1 and y = 2."""
    left = Room("r0", "kitchen", ((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)))
    right = Room("r1", "bathroom", ((4.0, 0.0), (8.0, 0.0), (8.0, 3.0), (4.0, 3.0)))
    door = Door(("r0", "r1"), ((4.0, 1.0), (4.0, 2.0)))
    toilet = HouseObject("o0", "toilet", "r1", (7.5, 2.5), (0.45, 0.7), math.pi / 2, 0.75)
    sink = HouseObject("o1", "sink", "r0", (1.0, 0.35), (0.8, 0.6), 0.0, 0.9)
    return House("two-rooms", (left, right), (door,), (toilet, sink))


def problem(house: House) -> str:
    with pytest.raises(HouseFormatError) as info:
        validate_house(house)
    return str(info.value)


def dict_problem(d: dict) -> str:
    with pytest.raises(HouseFormatError) as info:
        house_from_dict(d)
    return str(info.value)


def test_handmade_two_room_house_is_valid():
    validate_house(two_room_house())


def test_generated_house_round_trips_through_dict():
    house = generate_house(3)
    assert house_from_dict(house_to_dict(house)) == house


def test_generated_house_round_trips_through_json_file(tmp_path):
    house = generate_house(4)
    path = save_house(house, tmp_path / "h4.json")
    assert json.loads(path.read_text())["format"] == HOUSE_FORMAT
    assert load_house(path) == house


def test_clockwise_polygon_is_rejected_naming_the_room():
    house = two_room_house()
    cw = Room("r1", "bathroom", tuple(reversed(house.rooms[1].polygon)))
    message = problem(replace(house, rooms=(house.rooms[0], cw)))
    assert "room 'r1'" in message and "clockwise" in message


def test_self_intersecting_polygon_is_rejected():
    house = two_room_house()
    bow_tie = Room("r0", "kitchen", ((0.0, 0.0), (4.0, 3.0), (4.0, 0.0), (0.0, 3.0)))
    message = problem(replace(house, rooms=(bow_tie, house.rooms[1])))
    assert "room 'r0'" in message and "self-intersecting" in message


def test_polygon_with_two_distinct_vertices_is_rejected():
    house = two_room_house()
    line = Room("r0", "kitchen", ((0.0, 0.0), (4.0, 0.0), (0.0, 0.0)))
    message = problem(replace(house, rooms=(line, house.rooms[1])))
    assert "room 'r0'" in message


def test_repeated_closing_vertex_is_rejected():
    house = two_room_house()
    closed = Room("r0", "kitchen", house.rooms[0].polygon + ((0.0, 0.0),))
    assert "repeats vertex" in problem(replace(house, rooms=(closed, house.rooms[1])))


def test_object_outside_its_room_is_rejected_naming_the_object():
    house = two_room_house()
    stray = replace(house.objects[0], center=(2.0, 2.0))  # toilet of r1 standing in r0
    message = problem(replace(house, objects=(stray, house.objects[1])))
    assert "object 'o0'" in message and "outside" in message


def test_object_with_zero_height_or_upper_case_category_is_rejected():
    house = two_room_house()
    flat = replace(house.objects[0], height=0.0)
    assert "height" in problem(replace(house, objects=(flat,)))
    shouty = replace(house.objects[0], category="Toilet")
    assert "lower-case" in problem(replace(house, objects=(shouty,)))


def test_door_not_on_a_shared_wall_is_rejected_naming_the_door():
    house = two_room_house()
    outer = Door(("r0", "r1"), ((1.0, 0.0), (2.0, 0.0)))  # on r0's outer south wall only
    message = problem(replace(house, doors=(outer,)))
    assert "door 0 (r0-r1)" in message and "not on a wall shared" in message


def test_door_a_bit_off_the_wall_is_rejected_but_within_tolerance_is_accepted():
    house = two_room_house()
    off = Door(("r0", "r1"), ((4.1, 1.0), (4.1, 2.0)))
    assert "not on a wall shared" in problem(replace(house, doors=(off,)))
    close = Door(("r0", "r1"), ((4.01, 1.0), (4.01, 2.0)))
    validate_house(replace(house, doors=(close,)))


def test_door_much_longer_than_a_metre_is_rejected():
    house = two_room_house()
    wide = Door(("r0", "r1"), ((4.0, 0.2), (4.0, 2.9)))
    assert "long" in problem(replace(house, doors=(wide,)))


def test_door_across_a_t_junction_vertex_lies_on_the_outline():
    house = two_room_house()
    split = Room("r1", "bathroom", ((4.0, 0.0), (8.0, 0.0), (8.0, 3.0), (4.0, 3.0), (4.0, 1.5)))
    validate_house(replace(house, rooms=(house.rooms[0], split)))


def test_disconnected_room_is_rejected_naming_it():
    house = two_room_house()
    island = Room("r2", "bedroom", ((0.0, 3.0), (4.0, 3.0), (4.0, 6.0), (0.0, 6.0)))
    message = problem(replace(house, rooms=house.rooms + (island,)))
    assert "not reachable" in message and "'r2'" in message


def test_duplicate_room_id_is_rejected():
    house = two_room_house()
    assert "duplicate" in problem(replace(house, rooms=(house.rooms[0], house.rooms[0])))


def test_bad_format_string_is_rejected():
    d = house_to_dict(two_room_house())
    d["format"] = "lfg-house/2"
    assert "format" in dict_problem(d)


def test_nan_coordinate_is_rejected_naming_the_room():
    d = house_to_dict(two_room_house())
    d["rooms"][1]["polygon"][2][0] = float("nan")
    message = dict_problem(d)
    assert "room 'r1'" in message and "not finite" in message


def test_nan_in_a_house_built_in_code_is_rejected():
    house = two_room_house()
    bad = replace(house.objects[1], center=(float("nan"), 1.0))
    message = problem(replace(house, objects=(house.objects[0], bad)))
    assert "object 'o1'" in message and "non-finite" in message


def test_missing_key_and_wrong_type_are_named():
    d = house_to_dict(two_room_house())
    del d["rooms"][0]["polygon"]
    assert "room 'r0': missing key 'polygon'" in dict_problem(d)
    d = house_to_dict(two_room_house())
    d["objects"][0]["height"] = "tall"
    assert "object 'o0'" in dict_problem(d)


def test_first_problem_is_reported_rooms_before_objects():
    house = two_room_house()
    cw = Room("r1", "bathroom", tuple(reversed(house.rooms[1].polygon)))
    stray = replace(house.objects[1], center=(50.0, 50.0))
    message = problem(replace(house, rooms=(house.rooms[0], cw), objects=(stray,)))
    assert "room 'r1'" in message


def test_load_house_prefixes_the_path_on_errors(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(HouseFormatError, match="broken.json"):
        load_house(path)


def test_episodes_round_trip_beside_the_house_file(tmp_path):
    episodes = [EpisodeSpec("e0", (1.5, 2.0), 0.5, "toilet"), EpisodeSpec("e1", (6.0, 1.0), -1.0, "sink")]
    path = episodes_path_for(tmp_path / "h.json")
    assert path == tmp_path / "h.episodes.json"
    save_episodes(episodes, path)
    assert load_episodes(path) == episodes


def test_episode_with_nan_start_or_empty_category_is_rejected(tmp_path):
    path = tmp_path / "h.episodes.json"
    path.write_text('[{"episode_id": "e0", "start": [NaN, 1.0], "heading_rad": 0.0, "object_category": "bed"}]')
    with pytest.raises(EpisodeFormatError, match="episode 'e0'"):
        load_episodes(path)
    path.write_text('[{"episode_id": "e1", "start": [1.0, 1.0], "heading_rad": 0.0, "object_category": ""}]')
    with pytest.raises(EpisodeFormatError, match="episode 'e1'"):
        load_episodes(path)
    with pytest.raises(EpisodeFormatError, match="duplicate"):
        save_episodes([EpisodeSpec("e0", (1, 1), 0, "bed"), EpisodeSpec("e0", (2, 2), 0, "bed")], path)


def test_points_in_polygon_knows_inside_from_outside():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    inside = points_in_polygon(np.array([[1.0, 1.0], [3.0, 1.0], [-0.1, 0.5], [1.9, 1.9]]), square)
    assert inside.tolist() == [True, False, False, True]


def test_self_intersection_finder_accepts_collinear_vertices_and_finds_bow_ties():
    with_t_junction = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    assert polygon_self_intersections(with_t_junction) == []
    bow_tie = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]])
    assert polygon_self_intersections(bow_tie) == [(0, 2)]


def test_segment_on_outline_needs_the_whole_segment_on_the_boundary():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    assert segment_on_outline(np.array([[2.0, 0.5], [2.0, 1.5]]), square)
    assert not segment_on_outline(np.array([[2.0, 1.5], [2.0, 2.5]]), square)  # runs past the corner
    assert not segment_on_outline(np.array([[1.0, 0.5], [1.0, 1.5]]), square)  # inside the room


def test_object_footprint_runs_size0_along_yaw():
    corners = oriented_rectangle((1.0, 1.0), (2.0, 0.5), math.pi / 2)
    assert np.allclose(corners.min(axis=0), [0.75, 0.0])
    assert np.allclose(corners.max(axis=0), [1.25, 2.0])
