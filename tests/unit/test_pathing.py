"""Traversability and geodesic distances (services/planner/pathing.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.pathing import (
    AgentOutsideGridError,
    DistanceField,
    NoTraversableStartError,
    UnreachableTargetError,
    _coarsen_min,
    traversable_mask,
)
from shared.geometry import FREE, OCCUPIED, UNKNOWN, GridSpec, Pose2D

CELL_M = 0.05


def grid(rows: int, cols: int, fill: int = FREE) -> tuple[np.ndarray, GridSpec]:
    return np.full((rows, cols), fill, dtype=np.uint8), GridSpec(0.0, 0.0, CELL_M, rows, cols)


def pose_at(spec: GridSpec, row: int, col: int, yaw_rad: float = 0.0) -> Pose2D:
    x, y = spec.cell_to_world(row, col)
    return Pose2D(float(x), float(y), yaw_rad)


def field_for(occupancy: np.ndarray, spec: GridSpec, row: int, col: int, **kwargs) -> DistanceField:
    return DistanceField(traversable_mask(occupancy), spec, pose_at(spec, row, col),
                         known=occupancy != UNKNOWN, **kwargs)


def detour_map() -> tuple[np.ndarray, GridSpec]:
    """100 x 100 free cells with a wall along col 50 from row 0 up to row 79."""
    occupancy, spec = grid(100, 100)
    occupancy[0:80, 50:52] = OCCUPIED
    return occupancy, spec


def test_straight_corridor_distance_equals_its_length():
    occupancy, spec = grid(40, 120)
    occupancy[0, :] = OCCUPIED
    occupancy[-1, :] = OCCUPIED
    field = field_for(occupancy, spec, 20, 10)
    assert float(field.distance_at(20, 100)) == pytest.approx(90 * CELL_M, abs=1e-9)


def test_wall_forces_a_detour_longer_than_the_straight_line():
    occupancy, spec = detour_map()
    field = field_for(occupancy, spec, 20, 20)
    straight_m = 60 * CELL_M
    # The wall inflated by 4.6 cells blocks cols 48..53 up to row 83: any way round crosses them
    # at row >= 84. Lower bound: straight lines to (84, 48), along to (84, 53), to the target;
    # upper bound: one feasible 8-connected path, up col 20, diagonally to (84, 46), along row
    # 84 to col 55, diagonally back down.
    lower_m = (math.hypot(84 - 20, 48 - 20) + 5 + math.hypot(84 - 20, 80 - 53)) * CELL_M
    upper_m = ((26 * math.sqrt(2) + 38) + 9 + (25 * math.sqrt(2) + 39)) * CELL_M
    dist_m = float(field.distance_at(20, 80))
    assert dist_m > 2.0 * straight_m
    assert lower_m <= dist_m <= upper_m


def test_target_walled_in_is_unreachable():
    occupancy, spec = grid(100, 100)
    occupancy[60:90, 60] = OCCUPIED
    occupancy[60:90, 89] = OCCUPIED
    occupancy[60, 60:90] = OCCUPIED
    occupancy[89, 60:90] = OCCUPIED
    field = field_for(occupancy, spec, 20, 20)
    assert np.isinf(field.distance_at(75, 75))
    with pytest.raises(UnreachableTargetError):
        field.path_to(75, 75)


def test_inflation_closes_a_gap_narrower_than_the_robot():
    occupancy, spec = grid(60, 100)
    occupancy[:, 50] = OCCUPIED
    occupancy[27:33, 50] = FREE  # a 0.30 m gap: the robot is 0.36 m wide
    mask = traversable_mask(occupancy)
    assert not mask[30, 50]
    field = DistanceField(mask, spec, pose_at(spec, 30, 20))
    assert np.isinf(field.distance_at(30, 80))


def test_a_door_wider_than_the_inflated_robot_stays_open():
    occupancy, spec = grid(60, 100)
    occupancy[:, 50] = OCCUPIED
    occupancy[23:37, 50] = FREE  # 0.70 m door
    field = DistanceField(traversable_mask(occupancy), spec, pose_at(spec, 30, 20))
    assert float(field.distance_at(30, 80)) == pytest.approx(60 * CELL_M, abs=1e-9)


def test_inflation_blocks_cells_within_radius_plus_margin_only():
    occupancy, spec = grid(41, 41)
    occupancy[20, 20] = OCCUPIED
    mask = traversable_mask(occupancy, robot_radius_m=0.18, margin_m=0.05)  # 4.6 cells
    assert not mask[20, 24] and mask[20, 25]
    assert not mask[23, 23] and mask[24, 24]  # 4.24 cells blocked, 5.66 cells free


def test_unknown_cells_are_traversable():
    occupancy, spec = grid(50, 50, fill=UNKNOWN)
    field = DistanceField(traversable_mask(occupancy), spec, pose_at(spec, 10, 10))
    assert float(field.distance_at(10, 40)) == pytest.approx(30 * CELL_M)


def test_extra_obstacle_cells_are_inflated_like_occupied_cells():
    occupancy, spec = grid(41, 41)
    cells = np.array([[20, 20], [100, 100], [-1, 5]], dtype=np.int32)  # off-grid cells are ignored
    from_cells = traversable_mask(occupancy, extra_obstacles=cells)
    extra_mask = np.zeros((41, 41), dtype=bool)
    extra_mask[20, 20] = True
    occupancy_with_cell = occupancy.copy()
    occupancy_with_cell[20, 20] = OCCUPIED
    np.testing.assert_array_equal(from_cells, traversable_mask(occupancy_with_cell))
    np.testing.assert_array_equal(traversable_mask(occupancy, extra_obstacles=extra_mask), from_cells)


def test_path_runs_from_start_to_target_through_traversable_adjacent_cells():
    occupancy, spec = detour_map()
    mask = traversable_mask(occupancy)
    field = DistanceField(mask, spec, pose_at(spec, 20, 20))
    path = field.path_to(20, 80)
    assert tuple(path[0]) == (20, 20)
    assert tuple(path[-1]) == (20, 80)
    steps = np.abs(np.diff(path, axis=0))
    assert steps.max() == 1 and steps.sum(axis=1).min() >= 1
    assert mask[path[:, 0], path[:, 1]].all()
    assert path[:, 0].max() >= 84  # it went round the wall's inflated end


def test_path_to_the_start_cell_is_that_cell():
    occupancy, spec = grid(30, 30)
    field = field_for(occupancy, spec, 10, 10)
    np.testing.assert_array_equal(field.path_to(10, 10), [[10, 10]])


def test_blocked_agent_cell_starts_from_the_nearest_traversable_cell():
    occupancy, spec = grid(60, 60)
    occupancy[:, 30] = OCCUPIED
    mask = traversable_mask(occupancy)
    field = DistanceField(mask, spec, pose_at(spec, 20, 28))  # 0.1 m from the wall: inflated
    assert field.start_relocated
    assert field.start_cell == (20, 25)
    assert mask[field.start_cell]
    assert float(field.distance_at(*field.start_cell)) == 0.0
    assert np.isfinite(field.distance_at(20, 5))


def test_boxed_in_agent_raises_no_traversable_start():
    occupancy, spec = grid(60, 60)
    occupancy[10:50, 10:50] = OCCUPIED
    with pytest.raises(NoTraversableStartError):
        field_for(occupancy, spec, 30, 30)


def test_agent_outside_the_grid_raises():
    occupancy, spec = grid(20, 20)
    with pytest.raises(AgentOutsideGridError):
        DistanceField(traversable_mask(occupancy), spec, Pose2D(-1.0, 0.5, 0.0))


def test_cells_beyond_the_crop_of_the_known_area_are_infinitely_far():
    occupancy, spec = grid(200, 200, fill=UNKNOWN)
    occupancy[90:110, 90:110] = FREE
    field = field_for(occupancy, spec, 100, 100, crop_margin_m=1.0)
    assert np.isfinite(field.distance_at(100, 129))  # 0.95 m past the known area
    assert np.isinf(field.distance_at(100, 131))
    assert np.isinf(field.distance_at(500, -3))  # off the grid


def test_coarse_field_on_a_large_crop_stays_close_to_the_exact_one():
    occupancy, spec = detour_map()
    exact = field_for(occupancy, spec, 20, 20)
    coarse = field_for(occupancy, spec, 20, 20, max_exact_cells=3000)
    assert coarse.block_cells == 2
    targets = np.array([[20, 80], [95, 95], [5, 45], [60, 10]])
    exact_m = exact.distance_at(targets[:, 0], targets[:, 1])
    coarse_m = coarse.distance_at(targets[:, 0], targets[:, 1])
    np.testing.assert_allclose(coarse_m, exact_m, atol=0.15)
    assert np.isinf(coarse.distance_at(40, 50))  # a blocked cell stays blocked
    path = coarse.path_to(20, 80)
    assert tuple(path[0]) == (20, 20) and tuple(path[-1]) == (20, 80)
    assert np.abs(np.diff(path, axis=0)).max() <= 3  # block centres, exact end points


# ------------------------------------------------------------------------------------ clearance cost


def _room_with_a_pillar() -> tuple[np.ndarray, GridSpec]:
    """A 3 m x 6 m room with a pillar in the middle of the straight line from (30, 10) to (30, 110)."""
    occupancy, spec = grid(60, 120)
    occupancy[27:33, 58:62] = OCCUPIED
    return occupancy, spec


def _clearance_along(path: np.ndarray, occupancy: np.ndarray) -> float:
    """The smallest distance (m) from a path cell to an occupied cell."""
    occupied = np.argwhere(occupancy == OCCUPIED)
    gaps = np.hypot(path[:, None, 0] - occupied[None, :, 0], path[:, None, 1] - occupied[None, :, 1])
    return float(gaps.min()) * CELL_M


def test_clearance_cost_keeps_the_path_further_from_obstacles():
    occupancy, spec = _room_with_a_pillar()
    plain = field_for(occupancy, spec, 30, 10)
    kept_off = field_for(occupancy, spec, 30, 10, clearance_weight=2.0, clearance_band_m=0.25)
    plain_gap = _clearance_along(plain.path_to(30, 110), occupancy)
    kept_gap = _clearance_along(kept_off.path_to(30, 110), occupancy)
    assert plain_gap < 0.26  # the shortest path grazes the inflated pillar (4.6 cells = 0.23 m)
    assert kept_gap > plain_gap + 0.1
    # the detour is dearer than plain metres, and open space still costs plain metres
    assert float(kept_off.distance_at(30, 110)) > float(plain.distance_at(30, 110))
    assert float(kept_off.distance_at(5, 10)) == pytest.approx(float(plain.distance_at(5, 10)), rel=1e-9)


def test_clearance_cost_is_off_by_default_and_checked():
    occupancy, spec = _room_with_a_pillar()
    assert float(field_for(occupancy, spec, 30, 10).distance_at(30, 30)) == pytest.approx(20 * CELL_M)
    with pytest.raises(ValueError):
        field_for(occupancy, spec, 30, 10, clearance_weight=-1.0)
    with pytest.raises(ValueError):
        field_for(occupancy, spec, 30, 10, clearance_weight=1.0, clearance_band_m=0.0)


def test_clearance_cost_on_a_coarse_field_still_keeps_off_obstacles():
    occupancy, spec = _room_with_a_pillar()
    coarse = field_for(occupancy, spec, 30, 10, max_exact_cells=2000, clearance_weight=2.0)
    assert coarse.block_cells == 2
    plain_coarse = field_for(occupancy, spec, 30, 10, max_exact_cells=2000)
    assert _clearance_along(coarse.path_to(30, 110), occupancy) > \
        _clearance_along(plain_coarse.path_to(30, 110), occupancy)


@pytest.mark.parametrize("block", [2, 3])
def test_coarsening_takes_each_tiles_cheapest_cell_and_pads_ragged_edges_with_inf(block: int) -> None:
    rng = np.random.default_rng(block)
    costs = np.where(rng.random((11, 8)) < 0.6, 1.0 + rng.random((11, 8)), np.inf)
    coarse = _coarsen_min(costs, block)
    assert coarse.shape == (math.ceil(11 / block), math.ceil(8 / block))
    for row, col in np.ndindex(coarse.shape):
        tile = costs[row * block:(row + 1) * block, col * block:(col + 1) * block]
        assert coarse[row, col] == tile.min()
