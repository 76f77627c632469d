"""Goal distance fields, success, episode generation/checking and SPL metrics on a hand-made corridor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from services.sim.episodes import (
    GOAL_CATEGORIES,
    MAX_GEODESIC_M,
    MIN_GEODESIC_M,
    SUCCESS_RADIUS_M,
    EpisodeError,
    EpisodeTruth,
    check_episode,
    generate_episode,
    goal_distance_field,
    goal_mask,
    soft_spl,
    spl,
    success_cells,
    viewable_instances,
)
from services.sim.house import EpisodeSpec
from services.sim.world import FLOOR_ID, WALL_ID, World, WorldObject, make_world
from shared.config import SimSettings
from shared.geometry import CameraModel, GridSpec, Pose2D

CELL_M = 0.05
CORRIDOR_Y_M = 0.525  # centre of a navigable row in the middle of the corridor


def corridor_world(length_m: float = 10.0, chair_x_m: float = 9.2, split_at_x_m: float | None = None) -> World:
    """A 1 m wide corridor along x in [0, length) (grid origin at -0.2 m, 4 wall cells around), closed at
    its east end by a chair that spans its width from x = chair_x_m to chair_x_m + 0.5."""
    margin = 4
    cols = int(round(length_m / CELL_M)) + 2 * margin
    rows = int(round(1.0 / CELL_M)) + 2 * margin
    grid = GridSpec(-margin * CELL_M, -margin * CELL_M, CELL_M, rows, cols)
    xs, ys = grid.cell_to_world(*np.mgrid[0:rows, 0:cols])
    surface = np.full(grid.shape, WALL_ID, dtype=np.int32)
    surface[(xs > 0) & (xs < length_m) & (ys > 0) & (ys < 1.0)] = FLOOR_ID
    surface[(surface == FLOOR_ID) & (xs > chair_x_m) & (xs < chair_x_m + 0.5)] = 1
    if split_at_x_m is not None:
        surface[(surface == FLOOR_ID) & (np.abs(xs - split_at_x_m) < 0.1)] = WALL_ID
    return make_world("corridor", grid, surface, {1: WorldObject(1, "chair", 0.9)})


def closet_world(with_open_chair: bool = True) -> World:
    """The corridor, with a second chair (id 2, x 3.0-3.3) bricked into the wall north of it: 0.4 m from the
    corridor's navigable strip, so within a metre of it, but behind 0.2 m of wall on every side."""
    margin = 4
    grid = GridSpec(-margin * CELL_M, -margin * CELL_M, CELL_M, int(round(1.8 / CELL_M)) + 2 * margin,
                    int(round(10.0 / CELL_M)) + 2 * margin)
    xs, ys = grid.cell_to_world(*np.mgrid[0:grid.rows, 0:grid.cols])
    surface = np.full(grid.shape, WALL_ID, dtype=np.int32)
    surface[(xs > 0) & (xs < 10.0) & (ys > 0) & (ys < 1.0)] = FLOOR_ID
    if with_open_chair:
        surface[(surface == FLOOR_ID) & (xs > 9.2) & (xs < 9.7)] = 1
    surface[(xs > 3.0) & (xs < 3.3) & (ys > 1.2) & (ys < 1.4)] = 2
    objects = {2: WorldObject(2, "chair", 0.9)} | ({1: WorldObject(1, "chair", 0.9)} if with_open_chair else {})
    return make_world("closet", grid, surface, objects)


def test_only_a_goal_the_camera_can_see_from_the_floor_counts():
    world, camera = closet_world(), CameraModel()
    assert viewable_instances(world, "chair", camera) == {1}
    assert goal_mask(world, "chair").sum() > goal_mask(world, "chair", camera).sum() > 0
    start = Pose2D(1.025, CORRIDOR_Y_M, 0.0)
    # Without the camera the bricked-in chair is a shortcut: its success cells start 1.5 m down the corridor.
    assert EpisodeTruth.build(world, "chair").geodesic_to_goal(start) < 2.0
    assert EpisodeTruth.build(world, "chair", camera=camera).geodesic_to_goal(start) == pytest.approx(8.225 - 1.025,
                                                                                                       abs=1e-4)
    row, col = world.grid.world_to_cell(3.15, 0.775)
    assert success_cells(world, "chair")[row, col] and not success_cells(world, "chair", camera=camera)[row, col]
    # A smaller camera threshold cannot reveal it either: no pixel of it is ever drawn.
    assert viewable_instances(world, "chair", camera, min_pixels=1) == {1}


def test_a_world_whose_only_goal_is_walled_in_has_no_episode_for_it():
    world, camera = closet_world(with_open_chair=False), CameraModel()
    assert viewable_instances(world, "chair", camera) == frozenset()
    generate_episode(world, seed=0, episode_id="blind")  # without a camera the hidden chair still counts
    with pytest.raises(EpisodeError, match="no valid episode"):
        generate_episode(world, seed=0, episode_id="x", camera=camera)
    with pytest.raises(EpisodeError, match="no instance of 'chair' that a robot can see"):
        check_episode(world, EpisodeSpec("hidden", (1.025, CORRIDOR_Y_M), 0.0, "chair"), camera=camera)


def test_a_world_whose_goals_are_all_in_view_gets_the_same_episodes_with_the_camera():
    world, camera = corridor_world(), CameraModel()
    for seed in range(4):
        assert (generate_episode(world, seed=seed, episode_id="e", camera=camera)
                == generate_episode(world, seed=seed, episode_id="e"))


def test_corridor_keeps_a_point_six_metre_strip_navigable():
    world = corridor_world()
    _, col = world.grid.world_to_cell(3.0, 0.5)
    assert world.navigable[:, col].sum() * CELL_M == pytest.approx(1.0 - 2 * 0.2)


def test_success_cells_are_navigable_cells_within_one_metre_of_the_goal():
    world = corridor_world()
    cells = success_cells(world, "chair")
    row, _ = world.grid.world_to_cell(1.0, CORRIDOR_Y_M)
    xs, _ = world.grid.cell_to_world(row, np.nonzero(cells[row])[0])
    # The nearest chair cell centre is at x = 9.225: success from x = 8.225 to the chair's clearance edge.
    assert xs.min() == pytest.approx(9.225 - 1.0)
    assert xs.max() == pytest.approx(9.225 - 0.25)
    assert np.all(world.navigable[cells])


def test_goal_distance_along_the_corridor_is_the_straight_run_to_the_success_zone():
    world = corridor_world()
    field = goal_distance_field(world, "chair")
    assert field.dtype == np.float32
    for x_m in (0.525, 3.225, 6.225):
        row, col = world.grid.world_to_cell(x_m, CORRIDOR_Y_M)
        assert field[row, col] == pytest.approx(8.225 - x_m, abs=1e-4)
    assert np.all(np.isinf(field[~world.navigable]))


def test_goal_distance_is_inf_where_a_wall_cuts_the_corridor():
    world = corridor_world(split_at_x_m=5.0)
    field = goal_distance_field(world, "chair")
    west = world.grid.world_to_cell(2.0, CORRIDOR_Y_M)
    east = world.grid.world_to_cell(7.0, CORRIDOR_Y_M)
    assert math.isinf(field[west]) and field[east] == pytest.approx(8.225 - 7.025, abs=1e-4)


def test_stop_within_one_metre_of_the_goal_is_a_success():
    truth = EpisodeTruth.build(corridor_world(), "chair")
    # Chair cells start at x = 9.2 (first centre 9.225).
    assert truth.is_success(Pose2D(9.225 - 0.95, CORRIDOR_Y_M, 0.0))
    assert not truth.is_success(Pose2D(9.225 - 1.05, CORRIDOR_Y_M, 0.0))
    assert truth.euclidean_to_goal(Pose2D(8.0, CORRIDOR_Y_M, 0.0)) == pytest.approx(1.225)
    assert truth.geodesic_to_goal(Pose2D(4.2, CORRIDOR_Y_M, 1.0)) == pytest.approx(8.225 - 4.225, abs=1e-4)
    assert truth.geodesic_to_goal(Pose2D(8.5, CORRIDOR_Y_M, 1.0)) == 0.0
    assert SUCCESS_RADIUS_M == 1.0


def test_generated_episode_is_deterministic_per_seed_and_within_bounds():
    world = corridor_world()
    first = generate_episode(world, seed=7, episode_id="ep-7")
    assert first == generate_episode(world, seed=7, episode_id="ep-7")
    assert first.object_category == "chair" and first.episode_id == "ep-7"
    truth = EpisodeTruth.build(world, "chair")
    starts = [generate_episode(world, seed=s, episode_id=f"ep-{s}") for s in range(8)]
    assert len({e.start for e in starts}) > 1
    for episode in starts:
        pose = Pose2D(*episode.start, episode.heading_rad)
        assert world.is_navigable_point(*episode.start)
        assert MIN_GEODESIC_M <= truth.geodesic_to_goal(pose) <= MAX_GEODESIC_M
        assert not truth.is_success(pose)
        assert -math.pi <= episode.heading_rad < math.pi
        check_episode(world, episode)


def test_generated_episode_respects_the_geodesic_bounds():
    world = corridor_world()
    truth = EpisodeTruth.build(world, "chair")
    for seed in range(5):
        episode = generate_episode(world, seed=seed, episode_id="near", min_geodesic_m=2.0, max_geodesic_m=3.0)
        assert 2.0 <= truth.geodesic_to_goal(Pose2D(*episode.start, 0.0)) <= 3.0


def test_sim_settings_refuse_a_geodesic_range_that_is_upside_down():
    assert SimSettings().episode_min_geodesic_m == MIN_GEODESIC_M
    with pytest.raises(ValidationError, match="LFG_SIM_EPISODE_MIN_GEODESIC_M"):
        SimSettings(episode_min_geodesic_m=8.0, episode_max_geodesic_m=6.0)


def test_world_without_any_goal_category_has_no_valid_episode():
    world = corridor_world()
    world = make_world("no-goal", world.grid, world.surface, {1: WorldObject(1, "sink", 0.9)})
    with pytest.raises(EpisodeError, match="no valid episode"):
        generate_episode(world, seed=0, episode_id="x")
    assert "sink" not in GOAL_CATEGORIES


def test_goals_too_close_for_the_minimum_distance_give_no_valid_episode():
    world = corridor_world(length_m=2.0, chair_x_m=1.5)
    with pytest.raises(EpisodeError, match="no valid episode"):
        generate_episode(world, seed=0, episode_id="x")


def test_check_episode_names_the_problem():
    world = corridor_world(split_at_x_m=5.0)
    check_episode(world, EpisodeSpec("ok", (7.025, CORRIDOR_Y_M), 0.0, "chair"))
    with pytest.raises(EpisodeError, match="not navigable"):
        check_episode(world, EpisodeSpec("wall", (3.0, 0.05), 0.0, "chair"))
    with pytest.raises(EpisodeError, match="has no instance of 'bed'"):
        check_episode(world, EpisodeSpec("absent", (7.025, CORRIDOR_Y_M), 0.0, "bed"))
    with pytest.raises(EpisodeError, match="reachable"):
        check_episode(world, EpisodeSpec("cut off", (2.025, CORRIDOR_Y_M), 0.0, "chair"))


def test_spl_is_success_times_shortest_over_the_longer_path():
    assert spl(True, 5.0, 10.0) == pytest.approx(0.5)
    assert spl(True, 5.0, 5.0) == pytest.approx(1.0)
    assert spl(True, 5.0, 4.0) == pytest.approx(1.0)
    assert spl(False, 5.0, 5.0) == 0.0
    with pytest.raises(ValueError):
        spl(True, -1.0, 2.0)


def test_soft_spl_replaces_success_by_the_fraction_of_distance_closed():
    # Ended 1 m from the goal after starting 4 m away: soft success 0.75; path 10 m for a 5 m optimum.
    assert soft_spl(1.0, 4.0, 5.0, 10.0) == pytest.approx(0.375)
    assert soft_spl(0.0, 4.0, 4.0, 4.0) == pytest.approx(1.0)
    assert soft_spl(6.0, 4.0, 4.0, 8.0) == 0.0
    assert soft_spl(math.inf, 4.0, 4.0, 8.0) == 0.0


def test_generated_house_episodes_start_outside_the_goal_rooms():
    from services.sim.generator import generate_house
    from services.sim.world import NO_ROOM, world_from_house

    for seed in range(6):
        world = world_from_house(generate_house(seed))
        spec = generate_episode(world, seed=seed, episode_id=f"e{seed}")
        goal_rooms = set(np.unique(world.room_of_cell[world.category_mask(spec.object_category)])) - {NO_ROOM}
        row, col = world.grid.world_to_cell(*spec.start)
        assert int(world.room_of_cell[row, col]) not in goal_rooms, seed
