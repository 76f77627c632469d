"""World raster (world_from_house, World) and the column ray-casting renderer, on hand-made worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from services.sim.house import Door, House, HouseObject, Room
from services.sim.render import Renderer, category_rgb
from services.sim.world import (
    FLOOR_ID,
    WALL_ID,
    World,
    WorldError,
    WorldObject,
    make_world,
    world_from_house,
)
from shared.geometry import ROBOT_RADIUS_M, CameraModel, GridSpec, Pose2D

CELL_M = 0.05
CAMERA = CameraModel()  # 160x120, HFOV 79 deg, camera 0.88 m, depth 0.5-5 m


def box_world(x_max_m: float, y_max_m: float, boxes=()) -> World:
    """Open floor on [0, x_max) x [0, y_max) inside a ring of wall cells (grid origin at -0.1 m);
    `boxes` are (category, x0, y0, x1, y1, height_m) axis-aligned objects."""
    origin_m = -0.1
    cols = int(round((x_max_m - origin_m) / CELL_M)) + 2
    rows = int(round((y_max_m - origin_m) / CELL_M)) + 2
    grid = GridSpec(origin_m, origin_m, CELL_M, rows, cols)
    xs, ys = grid.cell_to_world(*np.mgrid[0:rows, 0:cols])
    inside = (xs > 0) & (xs < x_max_m) & (ys > 0) & (ys < y_max_m)
    surface = np.where(inside, FLOOR_ID, WALL_ID).astype(np.int32)
    instances = {}
    for k, (category, x0, y0, x1, y1, height_m) in enumerate(boxes, start=1):
        surface[(xs > x0) & (xs < x1) & (ys > y0) & (ys < y1)] = k
        instances[k] = WorldObject(id=k, category=category, height_m=height_m)
    return make_world("box", grid, surface, instances)


def column_of_bearing(bearing_rad: float) -> float:
    """Image column (fractional) of a bearing, positive to the left."""
    return CAMERA.cx - CAMERA.focal_px * math.tan(bearing_rad)


CENTRE_COLS = (79, 80)
HORIZON_ROWS = (59, 60)


def test_wall_straight_ahead_gives_its_distance_at_the_centre_column():
    world = box_world(3.0, 4.0)
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    for row in HORIZON_ROWS:
        for col in CENTRE_COLS:
            assert frame.depth[row, col] == pytest.approx(2.0, abs=CELL_M)
            assert frame.semantic[row, col] == 0


def test_depth_is_z_depth_so_a_facing_wall_is_flat_across_columns():
    world = box_world(3.0, 4.0)
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    # The wall at x = 3 fills the whole horizon row (it spans y in [0, 4] at 2 m; half FOV reaches 1.65 m).
    np.testing.assert_allclose(frame.depth[60, :], 2.0, atol=CELL_M)


def test_object_in_view_gets_its_instance_id_at_the_right_columns():
    # A 1 m tall box to the left of the heading: its silhouette spans bearings atan(0.3/1.4)..atan(0.7/1.0).
    world = box_world(4.0, 4.0, boxes=[("chair", 2.0, 2.3, 2.4, 2.7, 1.0)])
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    left_col = column_of_bearing(math.atan2(0.7, 1.0))
    right_col = column_of_bearing(math.atan2(0.3, 1.4))
    row = frame.semantic[60]
    inside = np.arange(int(math.ceil(left_col)) + 1, int(math.floor(right_col)))
    outside = np.r_[0:int(math.floor(left_col)) - 1, int(math.ceil(right_col)) + 2:CAMERA.width_px]
    assert np.all(row[inside] == 1)
    assert np.all(row[outside] == 0)
    # Its near face is 1.0 m ahead: z-depth 1.0 wherever the near face is seen.
    near_face_cols = np.arange(int(math.ceil(column_of_bearing(math.atan2(0.7, 1.0)))) + 1,
                               int(math.floor(column_of_bearing(math.atan2(0.3, 1.0)))))
    np.testing.assert_allclose(frame.depth[60, near_face_cols], 1.0, atol=CELL_M)


def test_low_object_in_front_of_a_wall_shows_the_wall_above_it():
    # A 0.4 m box from 1.0 to 1.3 m ahead, the wall 2.0 m ahead.
    world = box_world(3.0, 4.0, boxes=[("couch", 2.0, 1.5, 2.3, 2.5, 0.4)])
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    col = 80
    tangents = CAMERA.row_tangents()
    # Rows whose ray is below 0.4 m at the front face (z = 1.0) see the front face.
    front_rows = np.nonzero(CAMERA.height_m + 1.0 * tangents <= 0.4 - 0.02)[0]
    # Rows whose ray is still above 0.4 m at the back (z = 1.3) pass over it and meet the wall.
    wall_rows = np.nonzero(CAMERA.height_m + 1.3 * tangents >= 0.4 + 0.02)[0]
    # Rows in between land on the top face.
    top_rows = np.nonzero((CAMERA.height_m + 1.0 * tangents >= 0.4 + 0.02)
                          & (CAMERA.height_m + 1.3 * tangents <= 0.4 - 0.02))[0]
    assert len(front_rows) and len(wall_rows) and len(top_rows)
    assert np.all(frame.semantic[front_rows, col] == 1)
    np.testing.assert_allclose(frame.depth[front_rows, col], 1.0, atol=CELL_M)
    assert np.all(frame.semantic[wall_rows, col] == 0)
    np.testing.assert_allclose(frame.depth[wall_rows, col], 2.0, atol=CELL_M)
    assert np.all(frame.semantic[top_rows, col] == 1)
    expected_top = (0.4 - CAMERA.height_m) / tangents[top_rows]
    np.testing.assert_allclose(frame.depth[top_rows, col], expected_top, atol=1e-4)


def test_depth_and_semantic_are_zero_beyond_max_range():
    # The far wall is 8 m ahead and a tall box sits 6 m ahead, both beyond the 5 m depth range.
    world = box_world(9.0, 4.0, boxes=[("tv", 7.0, 1.8, 7.2, 2.2, 2.0)])
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    assert np.all(frame.depth[40:62, 70:90] == 0.0)
    assert not np.any(frame.semantic == 1)
    assert frame.depth.max() <= CAMERA.max_depth_m


def test_floor_pixels_give_the_floor_distance():
    world = box_world(5.0, 4.0)
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    tangents = CAMERA.row_tangents()
    floor_z = CAMERA.height_m / -tangents[tangents < 0]
    rows = np.nonzero(tangents < 0)[0]
    # The far wall is 4 m ahead: rows whose floor point lies before it (and within depth range) see floor.
    floor_rows = rows[(floor_z < 3.9) & (floor_z >= CAMERA.min_depth_m)]
    assert len(floor_rows) > 20
    np.testing.assert_allclose(frame.depth[floor_rows, 80], floor_z[np.isin(rows, floor_rows)], rtol=1e-5)
    assert np.all(frame.semantic[floor_rows, 80] == 0)


def test_upward_pixels_that_pass_over_the_walls_see_nothing():
    # At 4 m the top row's ray is 0.88 + 4 * 0.613 = 3.3 m high, above the 2.5 m wall.
    world = box_world(5.0, 4.0)
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    assert frame.depth[0, 80] == 0.0
    assert frame.depth[HORIZON_ROWS[0], 80] == pytest.approx(4.0, abs=CELL_M)


def test_rendered_pixels_back_project_onto_the_surfaces_they_show():
    world = box_world(3.0, 2.5, boxes=[("bed", 1.8, 0.4, 2.6, 1.2, 0.6)])
    renderer = Renderer(world, CAMERA)
    floor_pixels = wall_pixels = bed_pixels = 0
    for yaw in (-0.6, 1.9, -2.4):
        pose = Pose2D(1.0, 1.6, yaw)
        frame = renderer.render(pose)
        x, y, height = CAMERA.backproject(frame.depth, pose)
        valid = frame.depth > 0
        # Every non-object pixel is either on the floor (height 0) or on the room's boundary walls.
        background = valid & (frame.semantic == 0)
        on_floor = np.abs(height) < 1e-4
        boundary_gap = np.minimum.reduce([np.abs(x), np.abs(x - 3.0), np.abs(y), np.abs(y - 2.5)])
        on_wall = (boundary_gap <= CELL_M / 2 + 1e-3) & (height >= -1e-4) & (height <= 2.5)
        assert np.all(on_floor[background] | on_wall[background])
        floor_pixels += int(on_floor[background].sum())
        wall_pixels += int(on_wall[background].sum())
        bed = valid & (frame.semantic == 1)
        bed_pixels += int(bed.sum())
        assert np.all(height[bed] <= 0.6 + 1e-3)
        assert np.all((x[bed] > 1.8 - CELL_M) & (x[bed] < 2.6 + CELL_M)
                      & (y[bed] > 0.4 - CELL_M) & (y[bed] < 1.2 + CELL_M))
    assert floor_pixels > 100 and wall_pixels > 1000 and bed_pixels > 100


def test_frame_has_the_camera_shape_and_types():
    camera = CameraModel(width_px=64, height_px=48)
    frame = Renderer(box_world(3.0, 3.0), camera).render(Pose2D(1.5, 1.5, 0.7))
    assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (48, 64) and frame.depth.dtype == np.float32
    assert frame.semantic.shape == (48, 64) and frame.semantic.dtype == np.int32


def test_category_colours_are_fixed_values_and_distinct():
    # Values pinned: they must not change between runs or Python processes (no salted hash()).
    assert category_rgb("chair") == (118, 189, 43)
    assert category_rgb("toilet") == category_rgb("toilet")
    assert len({category_rgb(c) for c in ("chair", "couch", "potted plant", "bed", "toilet", "tv")}) == 6


def test_object_pixels_are_drawn_in_their_category_colour():
    world = box_world(3.0, 4.0, boxes=[("chair", 1.8, 1.5, 2.2, 2.5, 1.0)])
    frame = Renderer(world, CAMERA).render(Pose2D(1.0, 2.0, 0.0))
    colour = np.array(category_rgb("chair"), dtype=np.float64)
    pixel = frame.rgb[60, 80].astype(np.float64)
    scale = pixel / colour
    assert 0.3 < scale.mean() <= 1.0
    np.testing.assert_allclose(scale, scale.mean(), atol=0.03)


# --- world_from_house ----------------------------------------------------------------------------------


def two_room_house() -> House:
    rooms = (Room("a", "living room", ((0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0))),
             Room("b", "kitchen", ((4.0, 0.0), (7.0, 0.0), (7.0, 3.0), (4.0, 3.0))))
    doors = (Door(("a", "b"), ((4.0, 1.0), (4.0, 2.0))),)
    objects = (HouseObject("chair_1", "chair", "a", (2.0, 1.5), (0.5, 0.4), 0.0, 0.9),
               HouseObject("fridge_1", "refrigerator", "b", (6.5, 2.5), (0.6, 0.6), math.pi / 4, 1.8))
    return House("two-rooms", rooms, doors, objects)


def test_house_walls_follow_the_outlines_except_at_the_door():
    world = world_from_house(two_room_house())
    row_wall, col_wall = world.grid.world_to_cell(4.0, 0.5)
    row_door, _ = world.grid.world_to_cell(4.0, 1.5)
    # The shared wall is 0.1 m thick: the two cells either side of x = 4.
    assert list(world.surface[row_wall, col_wall - 3:col_wall + 3]) == [0, 0, WALL_ID, WALL_ID, 0, 0]
    assert np.all(world.surface[row_door, col_wall - 3:col_wall + 3] == FLOOR_ID)
    # Outside the house is wall, and the margin keeps the house off the grid's edge.
    assert np.all(world.surface[0, :] == WALL_ID) and np.all(world.surface[:, -1] == WALL_ID)
    assert world.grid.origin_x_m < 0.0 and world.grid.origin_y_m < 0.0


def test_house_rooms_objects_and_navigable_cells_are_rasterised():
    world = world_from_house(two_room_house())
    assert world.room_types == {0: "living room", 1: "kitchen"}
    assert world.room_of_cell[world.grid.world_to_cell(1.0, 1.0)] == 0
    assert world.room_of_cell[world.grid.world_to_cell(5.0, 1.0)] == 1
    chair = world.category_mask("chair")
    assert chair.sum() * CELL_M**2 == pytest.approx(0.5 * 0.4, rel=0.15)
    assert world.instances[1] == WorldObject(1, "chair", 0.9, room=0, name="chair_1")
    assert world.categories() == {"chair", "refrigerator"}
    # The rotated fridge's footprint keeps its area.
    assert world.category_mask("refrigerator").sum() * CELL_M**2 == pytest.approx(0.36, rel=0.15)


def test_navigable_cells_keep_the_agent_radius_from_anything_solid():
    world = world_from_house(two_room_house())
    rows, cols = np.nonzero(world.navigable)
    xs, ys = world.grid.cell_to_world(rows, cols)
    solid_rows, solid_cols = np.nonzero(world.surface != FLOOR_ID)
    sx, sy = world.grid.cell_to_world(solid_rows, solid_cols)
    nearest, _ = cKDTree(np.column_stack([sx, sy])).query(np.column_stack([xs, ys]))
    # Centre-to-centre >= radius + half a cell: the agent's disc stays off every solid cell.
    assert nearest.min() >= ROBOT_RADIUS_M + CELL_M / 2 - 1e-9
    # The door (1 m wide) still connects the rooms.
    labels, _ = ndimage.label(world.navigable, structure=np.ones((3, 3)))
    a = labels[world.grid.world_to_cell(1.0, 1.0)]
    b = labels[world.grid.world_to_cell(5.5, 1.0)]
    assert a == b != 0


def test_world_rejects_surface_ids_without_an_object():
    grid = GridSpec(0.0, 0.0, CELL_M, 10, 10)
    surface = np.zeros((10, 10), dtype=np.int32)
    surface[4, 4] = 7
    with pytest.raises(WorldError, match="without objects"):
        make_world("bad", grid, surface, {})
