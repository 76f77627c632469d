"""Occupancy grid core: depth projection and fusion (services/mapping/grid.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.mapping.frontiers import extract_frontiers
from services.mapping.grid import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    DepthShapeError,
    MappingInputError,
    OccupancyGrid,
    UnknownBackendError,
    grid_spec_around,
    project_depth,
)
from shared.geometry import CameraModel, GridSpec, Pose2D

CAMERA = CameraModel()  # 160x120, HFOV 79 deg, camera 0.88 m, depth 0.5-5 m


def render_depth(
    camera: CameraModel,
    wall_distance_m: float | None = None,
    wall_bottom_m: float = 0.0,
    wall_top_m: float = 2.5,
) -> np.ndarray:
    """z-depth of a flat floor and, optionally, a wall plane facing the camera at a forward distance.

    Depth outside [min, max] becomes 0 (no reading), as the simulator renders it.
    """
    v = np.arange(camera.height_px, dtype=np.float64)[:, None]
    below_horizon = (v - camera.cy) / camera.focal_px  # tan of the depression angle
    with np.errstate(divide="ignore"):
        floor_z = np.where(below_horizon > 0, camera.height_m / below_horizon, np.inf)
    depth = np.broadcast_to(floor_z, (camera.height_px, camera.width_px)).copy()
    if wall_distance_m is not None:
        height_on_wall = camera.height_m - below_horizon * wall_distance_m
        hits_wall = (height_on_wall >= wall_bottom_m) & (height_on_wall <= wall_top_m)
        wall_z = np.where(hits_wall, wall_distance_m, np.inf)
        depth = np.minimum(depth, wall_z)
    depth[(depth < camera.min_depth_m) | (depth > camera.max_depth_m)] = 0.0
    return depth.astype(np.float32)


def render_oblique_wall(camera: CameraModel, distance_m: float, slope: float) -> np.ndarray:
    """z-depth of a floor and a tall wall along the line x = distance_m + slope * y (agent at the origin, yaw 0)."""
    lateral = (camera.cx - np.arange(camera.width_px, dtype=np.float64)) / camera.focal_px  # y / z of each column
    with np.errstate(divide="ignore"):
        wall_z = np.where(1.0 - slope * lateral > 0, distance_m / (1.0 - slope * lateral), np.inf)
    depth = render_depth(camera).astype(np.float64)  # floor only
    depth[depth == 0.0] = np.inf
    depth = np.minimum(depth, wall_z[None, :])
    depth[(depth < camera.min_depth_m) | (depth > camera.max_depth_m)] = 0.0
    return depth.astype(np.float32)


def cell_at(spec: GridSpec, x_m: float, y_m: float) -> tuple[int, int]:
    row, col = spec.world_to_cell(x_m, y_m)
    return int(row), int(col)


@pytest.fixture
def spec() -> GridSpec:
    return grid_spec_around(0.0, 0.0, size_m=20.0)


def test_grid_spec_is_centred_on_the_start_position() -> None:
    spec = grid_spec_around(3.0, -2.0, size_m=40.0, cell_m=0.05)
    assert spec.shape == (800, 800)
    assert spec.origin_x_m == pytest.approx(-17.0)
    assert spec.origin_y_m == pytest.approx(-22.0)
    assert cell_at(spec, 3.01, -1.99) == (400, 400)


def test_grid_spec_rejects_non_positive_cell_size() -> None:
    with pytest.raises(MappingInputError):
        grid_spec_around(0.0, 0.0, cell_m=0.0)


def test_projected_pixel_lands_where_rotation_and_translation_put_it() -> None:
    depth = np.zeros((CAMERA.height_px, CAMERA.width_px), dtype=np.float32)
    row_px, col_px, z_m = 30, 20, 2.0
    depth[row_px, col_px] = z_m
    pose = Pose2D(2.0, -1.0, math.pi / 2)  # facing +y: forward is +y, left is -x
    points = project_depth(depth, pose, CAMERA)
    left_m = (CAMERA.cx - col_px) * z_m / CAMERA.focal_px
    up_m = (CAMERA.cy - row_px) * z_m / CAMERA.focal_px
    assert len(points) == 1
    assert points.x_m[0] == pytest.approx(2.0 - left_m)
    assert points.y_m[0] == pytest.approx(-1.0 + z_m)
    assert points.height_m[0] == pytest.approx(CAMERA.height_m + up_m)
    assert (points.row_px[0], points.col_px[0]) == (row_px, col_px)


def test_projection_drops_pixels_without_a_reading_and_out_of_range() -> None:
    depth = np.full((CAMERA.height_px, CAMERA.width_px), 2.0, dtype=np.float32)
    depth[0, 0] = 0.0
    depth[0, 1] = 0.3  # closer than min depth
    depth[0, 2] = 7.0  # beyond max depth
    depth[0, 3] = np.nan
    points = project_depth(depth, Pose2D(0.0, 0.0, 0.0), CAMERA)
    assert len(points) == CAMERA.height_px * CAMERA.width_px - 4


def test_torch_projection_matches_numpy_within_a_tenth_of_a_millimetre() -> None:
    pytest.importorskip("torch")
    rng = np.random.default_rng(7)
    depth = rng.uniform(0.0, 5.5, size=(CAMERA.height_px, CAMERA.width_px)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    pose = Pose2D(13.7, -8.2, 2.3)
    reference = project_depth(depth, pose, CAMERA, backend="numpy")
    on_torch = project_depth(depth, pose, CAMERA, backend="torch")
    assert len(on_torch) == len(reference) > 10_000
    np.testing.assert_array_equal(on_torch.row_px, reference.row_px)
    np.testing.assert_array_equal(on_torch.col_px, reference.col_px)
    for name in ("x_m", "y_m", "height_m", "depth_m"):
        np.testing.assert_allclose(getattr(on_torch, name), getattr(reference, name), rtol=0, atol=1e-4)


def test_torch_backend_grid_equals_numpy_backend_grid(spec: GridSpec) -> None:
    pytest.importorskip("torch")
    depth = render_depth(CAMERA, wall_distance_m=3.02)
    pose = Pose2D(0.4, 0.3, 0.7)
    on_numpy = OccupancyGrid(spec)
    on_torch = OccupancyGrid(spec, backend="torch")
    on_numpy.integrate(depth, pose, CAMERA)
    on_torch.integrate(depth, pose, CAMERA)
    differing = np.count_nonzero(on_numpy.cells != on_torch.cells)
    assert differing <= 2  # float32 may move a point sitting on a cell edge


def test_unknown_backend_is_rejected(spec: GridSpec) -> None:
    with pytest.raises(UnknownBackendError):
        OccupancyGrid(spec, backend="jax")  # type: ignore[arg-type]
    with pytest.raises(UnknownBackendError):
        project_depth(np.zeros((120, 160)), Pose2D(0, 0, 0), CAMERA, backend="cupy")  # type: ignore[arg-type]


def test_depth_of_the_wrong_shape_is_rejected(spec: GridSpec) -> None:
    with pytest.raises(DepthShapeError):
        OccupancyGrid(spec).integrate(np.zeros((480, 640)), Pose2D(0, 0, 0), CAMERA)


def test_wall_at_known_distance_lands_in_the_right_cells(spec: GridSpec) -> None:
    wall_m = 3.02  # mid-cell, so no point sits on a cell edge
    grid = OccupancyGrid(spec)
    grid.integrate(render_depth(CAMERA, wall_distance_m=wall_m), Pose2D(0.0, 0.0, 0.0), CAMERA)
    occupied_rows, occupied_cols = np.nonzero(grid.cells == OCCUPIED)
    x, y = spec.cell_to_world(occupied_rows, occupied_cols)
    assert np.all(np.abs(x - wall_m) < spec.cell_m)
    half_width_m = wall_m * math.tan(math.radians(CAMERA.hfov_deg) / 2.0)
    for y_m in np.linspace(-0.95 * half_width_m, 0.95 * half_width_m, 9):
        assert grid.cells[cell_at(spec, wall_m, y_m)] == OCCUPIED
    assert grid.cells[cell_at(spec, wall_m, 1.2 * half_width_m)] == UNKNOWN  # outside the view


def test_floor_in_front_of_the_wall_becomes_free(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    grid.integrate(render_depth(CAMERA, wall_distance_m=3.02), Pose2D(0.0, 0.0, 0.0), CAMERA)
    for x_m in np.arange(0.3, 2.9, 0.2):
        assert grid.cells[cell_at(spec, x_m, 0.0)] == FREE
        assert grid.cells[cell_at(spec, x_m, 0.4 * x_m)] == FREE


def test_cells_behind_the_wall_stay_unknown(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    grid.integrate(render_depth(CAMERA, wall_distance_m=3.02), Pose2D(0.0, 0.0, 0.0), CAMERA)
    for x_m in np.arange(3.15, 6.0, 0.2):
        assert grid.cells[cell_at(spec, x_m, 0.0)] == UNKNOWN
    assert grid.cells[cell_at(spec, -0.5, 0.0)] == UNKNOWN  # behind the camera


def test_agent_footprint_is_free_even_without_any_reading(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    no_reading = np.zeros((CAMERA.height_px, CAMERA.width_px), dtype=np.float32)
    grid.integrate(no_reading, Pose2D(1.0, 2.0, 0.3), CAMERA)
    for angle in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
        assert grid.cells[cell_at(spec, 1.0 + 0.15 * math.cos(angle), 2.0 + 0.15 * math.sin(angle))] == FREE
    assert grid.cells[cell_at(spec, 1.0 + 0.3, 2.0)] == UNKNOWN
    assert np.count_nonzero(grid.cells == OCCUPIED) == 0
    footprint_cells = np.count_nonzero(grid.cells == FREE)
    assert footprint_cells == pytest.approx(math.pi * (0.18 / spec.cell_m) ** 2, rel=0.25)


def test_column_without_obstacle_is_free_up_to_max_range(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    grid.integrate(render_depth(CAMERA), Pose2D(0.0, 0.0, 0.0), CAMERA)  # open floor, far end unseen
    assert np.count_nonzero(grid.cells == OCCUPIED) == 0
    assert grid.cells[cell_at(spec, 4.9, 0.0)] == FREE
    assert grid.cells[cell_at(spec, 5.2, 0.0)] == UNKNOWN


def test_obstacle_above_the_height_band_is_not_an_obstacle(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    overhang = render_depth(CAMERA, wall_distance_m=2.02, wall_bottom_m=1.0, wall_top_m=2.5)
    grid.integrate(overhang, Pose2D(0.0, 0.0, 0.0), CAMERA)
    assert np.count_nonzero(grid.cells == OCCUPIED) == 0
    assert grid.cells[cell_at(spec, 3.0, 0.0)] == FREE


def test_low_obstacle_counts_when_band_reaches_down_to_it(spec: GridSpec) -> None:
    box = render_depth(CAMERA, wall_distance_m=2.02, wall_bottom_m=0.0, wall_top_m=0.3)
    default_band = OccupancyGrid(spec)
    default_band.integrate(box, Pose2D(0.0, 0.0, 0.0), CAMERA)
    assert default_band.cells[cell_at(spec, 2.02, 0.0)] == OCCUPIED
    raised_band = OccupancyGrid(spec)
    raised_band.integrate(box, Pose2D(0.0, 0.0, 0.0), CAMERA, obstacle_min_height_m=0.35)
    assert raised_band.cells[cell_at(spec, 2.02, 0.0)] != OCCUPIED


def test_rotated_and_translated_pose_puts_the_wall_ahead_of_the_agent(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    pose = Pose2D(1.0, -2.0, math.pi / 2)  # facing +y
    grid.integrate(render_depth(CAMERA, wall_distance_m=3.02), pose, CAMERA)
    occupied_rows, occupied_cols = np.nonzero(grid.cells == OCCUPIED)
    _, y = spec.cell_to_world(occupied_rows, occupied_cols)
    assert occupied_rows.size > 50
    assert np.all(np.abs(y - (-2.0 + 3.02)) < spec.cell_m)
    assert grid.cells[cell_at(spec, 1.0, -0.5)] == FREE
    assert grid.cells[cell_at(spec, 1.0, 2.0)] == UNKNOWN


def test_free_space_never_overwrites_an_occupied_cell(spec: GridSpec) -> None:
    grid = OccupancyGrid(spec)
    pillar = cell_at(spec, 2.0, 0.0)
    grid.mark_occupied([pillar[0]], [pillar[1]])
    grid.integrate(render_depth(CAMERA, wall_distance_m=4.02), Pose2D(0.0, 0.0, 0.0), CAMERA)
    assert grid.cells[pillar] == OCCUPIED


def test_points_outside_the_grid_are_ignored() -> None:
    small = grid_spec_around(0.0, 0.0, size_m=2.0)
    grid = OccupancyGrid(small)
    grid.integrate(render_depth(CAMERA, wall_distance_m=3.02), Pose2D(0.0, 0.0, 0.0), CAMERA)
    assert np.count_nonzero(grid.cells == OCCUPIED) == 0
    assert grid.cells[cell_at(small, 0.95, 0.0)] == FREE


def test_mark_occupied_ignores_cells_off_the_grid_and_counts_explored_fraction() -> None:
    spec = GridSpec(origin_x_m=0.0, origin_y_m=0.0, cell_m=0.1, rows=10, cols=10)
    grid = OccupancyGrid(spec)
    assert grid.explored_fraction() == 0.0
    grid.mark_occupied([0, 5, -1, 10], [0, 5, 3, 3])
    assert grid.cells[0, 0] == OCCUPIED and grid.cells[5, 5] == OCCUPIED
    assert grid.explored_fraction() == pytest.approx(0.02)
    grid.mark_occupied_xy([0.95], [0.15])
    assert grid.cells[1, 9] == OCCUPIED


def test_empty_obstacle_height_band_is_rejected(spec: GridSpec) -> None:
    with pytest.raises(MappingInputError):
        OccupancyGrid(spec).integrate(
            render_depth(CAMERA), Pose2D(0, 0, 0), CAMERA, obstacle_min_height_m=1.0, obstacle_max_height_m=0.5
        )


@pytest.mark.parametrize("slope", [0.7, 1.5, -2.0])
def test_oblique_wall_frees_nothing_behind_it_and_leaves_one_frontier(spec: GridSpec, slope: float) -> None:
    wall_m = 2.0
    grid = OccupancyGrid(spec)
    grid.integrate(render_oblique_wall(CAMERA, wall_m, slope), Pose2D(0.0, 0.0, 0.0), CAMERA)
    rows, cols = np.nonzero(grid.cells == FREE)
    x, y = spec.cell_to_world(rows, cols)
    beyond_wall_m = (x - (wall_m + slope * y)) / math.hypot(1.0, slope)
    assert beyond_wall_m.max() <= 0.0
    frontiers = extract_frontiers(grid.cells, spec, min_size_cells=4)
    assert len(frontiers) == 1  # the edge of the field of view, none along the wall


def test_depth_step_between_two_surfaces_is_not_closed(spec: GridSpec) -> None:
    near = render_depth(CAMERA, wall_distance_m=2.02)
    far = render_depth(CAMERA, wall_distance_m=4.02)
    depth = near.copy()
    depth[:, CAMERA.width_px // 2 :] = far[:, CAMERA.width_px // 2 :]  # right half sees farther
    grid = OccupancyGrid(spec)
    grid.integrate(depth, Pose2D(0.0, 0.0, 0.0), CAMERA)
    # The step lies between columns 79 and 80, on the optical axis: the cells just right of it
    # saw floor up to the far wall and must not be closed off by a line along the step.
    for x_m in np.arange(2.3, 3.8, 0.1):
        assert grid.cells[cell_at(spec, x_m, -0.03)] == FREE
    assert grid.cells[cell_at(spec, 4.02, -1.0)] == OCCUPIED
    assert grid.cells[cell_at(spec, 2.02, 1.0)] == OCCUPIED


def test_furniture_closer_than_min_depth_frees_nothing_behind_the_wall_above_it():
    """A low object right in front of the camera reads no depth, the wall above it does: the floor
    beyond that wall must stay unknown (regression: it was freed up to the maximum depth)."""
    camera = CameraModel(width_px=32, height_px=24)
    depth = np.zeros((24, 32), dtype=np.float32)
    horizon_rows = camera.row_tangents() > 0.02
    depth[horizon_rows, :] = 1.0  # a wall 1 m ahead, seen only above the horizon
    grid = OccupancyGrid(grid_spec_around(0.0, 0.0, size_m=12.0))
    grid.integrate(depth, Pose2D(0.0, 0.0, 0.0), camera)
    rows, cols = np.nonzero(grid.cells == FREE)
    xs, _ = grid.spec.cell_to_world(rows, cols)
    assert xs.max() < 0.5
