"""Gibson `sem_map` loading and Habitat pose conversions, on small synthetic npz files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.gibson import (
    FURNITURE_HEIGHT_M,
    SMALL_ITEM_OWN_HEIGHT_M,
    GibsonMapError,
    gibson_categories,
    habitat_rotation_to_yaw,
    habitat_to_world,
    load_gibson_world,
)
from services.sim.world import FLOOR_ID, WALL_ID
from shared.geometry import ROBOT_RADIUS_M

CHANNEL = {name: k for k, name in enumerate(gibson_categories(), start=1)}


def write_sem_map(path, sem_map: np.ndarray, origin_cm=(-100.0, -200.0)) -> None:
    np.savez(path, sem_map=sem_map.astype(np.uint8), origin_cm=np.asarray(origin_cm, dtype=np.float64),
             floor_height_m=np.float64(0.0), cell_cm=np.int64(5))


def synthetic_sem_map(rows: int = 60, cols: int = 80) -> np.ndarray:
    """Navigable floor in [10, 50) x [10, 70) with two chairs, and a dining table holding a cup."""
    sem_map = np.zeros((16, rows, cols), dtype=np.uint8)
    sem_map[0, 10:50, 10:70] = 1
    for r0, c0 in ((14, 14), (14, 30)):  # two separate chairs
        sem_map[0, r0 - 3:r0 + 9, c0 - 3:c0 + 9] = 0  # the navmesh keeps a gap around furniture
        sem_map[CHANNEL["chair"], r0:r0 + 6, c0:c0 + 6] = 1
    sem_map[0, 27:48, 37:68] = 0
    sem_map[CHANNEL["dining table"], 30:45, 40:65] = 1
    sem_map[CHANNEL["cup"], 36:38, 50:52] = 1  # overlaps the table top
    return sem_map


def test_gibson_categories_are_the_fifteen_channels_in_readme_order():
    assert gibson_categories() == [
        "chair", "couch", "potted plant", "bed", "toilet", "tv", "dining table", "oven", "sink",
        "refrigerator", "book", "clock", "vase", "cup", "bottle"]


def test_each_connected_footprint_becomes_one_instance(tmp_path):
    path = tmp_path / "Synthville.npz"
    write_sem_map(path, synthetic_sem_map())
    world = load_gibson_world(path)
    assert world.name == "Synthville"
    chairs = [obj for obj in world.instances.values() if obj.category == "chair"]
    assert len(chairs) == 2
    assert all((world.surface == obj.id).sum() == 36 for obj in chairs)
    assert world.categories() == {"chair", "dining table", "cup"}
    assert world.room_types == {} and np.all(world.room_of_cell == -1)


def test_small_items_stand_on_the_furniture_under_them(tmp_path):
    path = tmp_path / "Synthville.npz"
    write_sem_map(path, synthetic_sem_map())
    world = load_gibson_world(path)
    (cup,) = [obj for obj in world.instances.values() if obj.category == "cup"]
    (table,) = [obj for obj in world.instances.values() if obj.category == "dining table"]
    assert table.height_m == FURNITURE_HEIGHT_M["dining table"]
    assert cup.height_m == pytest.approx(FURNITURE_HEIGHT_M["dining table"] + SMALL_ITEM_OWN_HEIGHT_M["cup"])
    assert 0.8 <= cup.height_m <= 1.0
    # The cup keeps its own cells on top of the table's footprint.
    assert np.all(world.surface[36:38, 50:52] == cup.id)
    assert world.surface[35, 50] == table.id


def test_floor_channel_is_the_navigable_area_and_walls_are_the_rest(tmp_path):
    path = tmp_path / "Synthville.npz"
    sem_map = synthetic_sem_map()
    write_sem_map(path, sem_map)
    world = load_gibson_world(path)
    assert not np.any(world.navigable & (sem_map[0] == 0))
    assert world.navigable[25, 12] and world.navigable[12, 69]  # floor far from any object
    # Physical open floor reaches one agent radius (3.6 cells) beyond the navigable area, not further.
    assert world.surface[25, 9] == FLOOR_ID and world.surface[25, 7] == FLOOR_ID
    assert world.surface[25, 6] == WALL_ID and world.surface[0, 0] == WALL_ID
    assert np.all(world.surface[sem_map[0] > 0] == FLOOR_ID)
    assert ROBOT_RADIUS_M == pytest.approx(0.18)


def test_the_agent_keeps_its_radius_from_objects_the_floor_channel_runs_up_to(tmp_path):
    sem_map = np.zeros((16, 40, 60), dtype=np.uint8)
    sem_map[0, 5:35, 5:55] = 1
    sem_map[0, 15:25, 25:35] = 0
    sem_map[CHANNEL["couch"], 15:25, 25:35] = 1  # the floor channel touches the couch on every side
    path = tmp_path / "Touchville.npz"
    write_sem_map(path, sem_map)
    world = load_gibson_world(path)
    row = 20
    free_cols = np.flatnonzero(world.navigable[row, :25])
    # the last navigable centre west of the couch: 4 cells from its first cell, 3.5 cells (0.175 m) from its
    # edge, is under the 0.18 m radius; 5 cells (0.225 m to the edge) is enough
    assert free_cols.max() == 25 - 5
    assert world.navigable[row, 35 + 4] and not world.navigable[row, 35 + 3]
    # what is drawn does not change: the floor still runs up to the couch
    assert np.all(world.surface[row, 21:25] == FLOOR_ID)
    assert world.instances[int(world.surface[20, 30])].category == "couch"


def test_world_coordinates_of_a_gibson_map_start_at_the_grid_origin(tmp_path):
    path = tmp_path / "Synthville.npz"
    write_sem_map(path, synthetic_sem_map())
    world = load_gibson_world(path)
    assert (world.grid.origin_x_m, world.grid.origin_y_m, world.grid.cell_m) == (0.0, 0.0, 0.05)
    assert world.grid.shape == (60, 80)
    row, col = world.grid.world_to_cell(14 * 0.05 + 0.01, 30 * 0.05 + 0.01)  # x = col * 0.05, y = row * 0.05
    assert (int(row), int(col)) == (30, 14)


def test_malformed_sem_map_is_rejected(tmp_path):
    path = tmp_path / "Bad.npz"
    write_sem_map(path, np.zeros((5, 10, 10), dtype=np.uint8))
    with pytest.raises(GibsonMapError, match="sem_map must be"):
        load_gibson_world(path)
    np.savez(tmp_path / "Empty.npz", other=np.zeros(3))
    with pytest.raises(GibsonMapError, match="no 'sem_map'"):
        load_gibson_world(tmp_path / "Empty.npz")


def test_habitat_position_maps_to_the_readme_cell():
    origin_cm = (-875.0, -196.0)
    # row = (100 * 1.0 + 196) / 5 = 59.2, col = (100 * 2.0 + 875) / 5 = 215.0
    x_m, y_m = habitat_to_world((1.0, 0.17, 2.0), origin_cm)
    assert x_m == pytest.approx(215.0 * 0.05)
    assert y_m == pytest.approx(59.2 * 0.05)


def heading_quaternion(heading_rad: float) -> tuple[float, float, float, float]:
    """Habitat rotation (w, x, y, z) about the up (y) axis."""
    return (math.cos(heading_rad / 2), 0.0, math.sin(heading_rad / 2), 0.0)


@pytest.mark.parametrize("heading_deg, expected_yaw_deg", [
    (0.0, 180.0),    # Habitat faces -z: col decreasing, i.e. -x in our frame
    (90.0, -90.0),   # faces -x: row decreasing, i.e. -y
    (180.0, 0.0),    # faces +z: +x
    (-90.0, 90.0),   # faces +x: +y
    (30.0, -150.0),
])
def test_habitat_rotation_maps_to_our_yaw(heading_deg, expected_yaw_deg):
    yaw = habitat_rotation_to_yaw(heading_quaternion(math.radians(heading_deg)))
    assert math.cos(yaw - math.radians(expected_yaw_deg)) == pytest.approx(1.0)
    # Facing direction (dx, dy) = (-cos h, -sin h).
    h = math.radians(heading_deg)
    assert (math.cos(yaw), math.sin(yaw)) == pytest.approx((-math.cos(h), -math.sin(h)), abs=1e-12)


def test_habitat_left_turn_is_a_counter_clockwise_yaw_change():
    before = habitat_rotation_to_yaw(heading_quaternion(math.radians(10.0)))
    after = habitat_rotation_to_yaw(heading_quaternion(math.radians(40.0)))
    assert math.degrees(math.remainder(after - before, 2 * math.pi)) == pytest.approx(30.0)


def test_habitat_episodes_beside_a_map_are_placed_on_its_grid(tmp_path):
    import json

    from services.sim.worlds import WorldRequestError, load_world

    write_sem_map(tmp_path / "Synthville.npz", synthetic_sem_map(), origin_cm=(-100.0, -200.0))
    episode = {"episode_id": "7", "start_position": [0.5, 0.1, 1.0], "object_category": "bed",
               "start_rotation": list(heading_quaternion(math.radians(90.0)))}
    (tmp_path / "Synthville.episodes.json").write_text(json.dumps([episode]))
    name, _, episodes = load_world("gibson", "Synthville", 0, tmp_path)
    assert name == "Synthville" and len(episodes) == 1
    spec = episodes[0]
    # row = (50 + 200) / 5 = 50, col = (100 + 100) / 5 = 40
    assert spec.start == pytest.approx((40 * 0.05, 50 * 0.05))
    assert math.cos(spec.heading_rad - math.radians(-90.0)) == pytest.approx(1.0)
    assert spec.episode_id == "7" and spec.object_category == "bed"

    (tmp_path / "Synthville.episodes.json").write_text(json.dumps([{**episode, "object_category": "clock"}]))
    with pytest.raises(WorldRequestError, match="episode 0: .*not an ObjectNav goal"):
        load_world("gibson", "Synthville", 0, tmp_path)


@pytest.mark.parametrize("where", ["beside", "content"])
def test_habitats_own_gzipped_episode_files_are_read_as_they_come(tmp_path, where):
    """Habitat ships `content/<Scene>_episodes.json.gz` holding {"episodes": [...], ...}: no conversion."""
    import gzip
    import json

    from services.sim.worlds import load_world

    write_sem_map(tmp_path / "Synthville.npz", synthetic_sem_map(), origin_cm=(-100.0, -200.0))
    episodes = [{"episode_id": str(i), "start_position": [0.5, 0.1, 1.0], "object_category": "bed",
                 "start_rotation": list(heading_quaternion(math.radians(30.0 * i))),
                 "scene_id": "gibson/Synthville.glb"}
                for i in range(3)]
    folder = tmp_path / "content" if where == "content" else tmp_path
    folder.mkdir(exist_ok=True)
    with gzip.open(folder / "Synthville_episodes.json.gz", "wt") as f:
        json.dump({"episodes": episodes, "goals_by_category": {}}, f)
    _, _, from_habitat = load_world("gibson", "Synthville", 0, tmp_path)
    (folder / "Synthville_episodes.json.gz").unlink()
    (tmp_path / "Synthville.episodes.json").write_text(json.dumps(episodes))
    _, _, from_list = load_world("gibson", "Synthville", 0, tmp_path)
    assert [e.episode_id for e in from_habitat] == ["0", "1", "2"] and from_habitat == from_list


def test_a_gzip_bomb_of_episodes_is_refused(tmp_path, monkeypatch):
    import gzip

    import services.sim.gibson as gibson
    from services.sim.worlds import WorldRequestError, load_world

    monkeypatch.setattr(gibson, "MAX_EPISODES_BYTES", 1000)
    write_sem_map(tmp_path / "Synthville.npz", synthetic_sem_map())
    with gzip.open(tmp_path / "Synthville_episodes.json.gz", "wb") as f:
        f.write(b" " * 100_000)
    with pytest.raises(WorldRequestError, match="more than 0.001 MB of episodes"):
        load_world("gibson", "Synthville", 0, tmp_path)
