"""The saved map a mapping started again goes on with: what is read back is what was written, and a file
that is not such a map is refused with SavedMapError (never half-loaded)."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapping.episode_map import EpisodeMap, SavedMapError, load_map, save_map
from services.mapping.grid import OccupancyGrid, grid_spec_around
from services.mapping.instances import InstanceMap
from shared.geometry import FREE, OCCUPIED

SIZE_M, CELL_M = 10.0, 0.05
CELLS = grid_spec_around(0.0, 0.0, SIZE_M, CELL_M).rows


def _map() -> EpisodeMap:
    grid = OccupancyGrid(grid_spec_around(1.5, -2.0, SIZE_M, CELL_M))
    grid.cells[40:60, 30:70] = FREE
    grid.cells[45, 30:70] = OCCUPIED
    instances = InstanceMap(0.6)
    instances.update([("chair", 1.0, 1.0, 0.9), ("bed", 3.0, 0.0, 0.6)], step=1)
    instances.update([("chair", 1.2, 1.0, 0.7), ("chair", 4.0, 4.0, 0.8)], step=2)
    return EpisodeMap("ep-7", grid, instances, known_box=(40, 60, 30, 70), goal="bed", steps=12, last_frame_id=11)


def _load(path):
    return load_map(path, merge_radius_m=0.6, cell_m=CELL_M, cells_per_side=CELLS)


def test_a_saved_map_reads_back_whole(tmp_path):
    original = _map()
    save_map(original, tmp_path / "map.npz")
    restored = _load(tmp_path / "map.npz")
    assert (restored.episode_id, restored.goal, restored.steps, restored.last_frame_id, restored.known_box) == \
        ("ep-7", "bed", 12, 11, (40, 60, 30, 70))
    assert restored.grid.spec == original.grid.spec
    np.testing.assert_array_equal(restored.grid.cells, original.grid.cells)
    assert restored.instances.instances() == original.instances.instances()
    # merging goes on where it stopped: a new chair near the first joins it, a new object gets the next id
    assert restored.instances.update([("chair", 1.1, 1.1, 0.5), ("tv", 0.0, 0.0, 0.5)], step=3) == \
        original.instances.update([("chair", 1.1, 1.1, 0.5), ("tv", 0.0, 0.0, 0.5)], step=3) == [1, 4]
    assert not (tmp_path / "map.npz.partial").exists()


def test_a_map_without_goal_or_known_cells_reads_back(tmp_path):
    empty = EpisodeMap("ep-0", OccupancyGrid(grid_spec_around(0, 0, SIZE_M, CELL_M)), InstanceMap(0.6),
                       known_box=(CELLS, 0, CELLS, 0))
    save_map(empty, tmp_path / "map.npz")
    restored = _load(tmp_path / "map.npz")
    assert restored.goal is None and len(restored.instances) == 0 and not restored.grid.cells.any()


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04broken"])
def test_bytes_that_are_not_a_saved_map_are_refused(tmp_path, content):
    (tmp_path / "map.npz").write_bytes(content)
    with pytest.raises(SavedMapError, match="not a saved map"):
        _load(tmp_path / "map.npz")


def test_an_npz_of_other_arrays_is_refused(tmp_path):
    np.savez(tmp_path / "map.npz", occupancy=np.zeros((3, 3), dtype=np.uint8))
    with pytest.raises(SavedMapError):
        _load(tmp_path / "map.npz")


def test_a_map_saved_under_other_grid_settings_is_refused(tmp_path):
    save_map(_map(), tmp_path / "map.npz")
    with pytest.raises(SavedMapError, match="settings ask for"):
        load_map(tmp_path / "map.npz", merge_radius_m=0.6, cell_m=0.1, cells_per_side=100)


def test_a_window_that_does_not_fit_its_box_is_refused(tmp_path):
    save_map(_map(), tmp_path / "map.npz")
    with np.load(tmp_path / "map.npz") as saved:
        fields = dict(saved)
    fields["known_box"] = np.array([40, 61, 30, 70])
    np.savez(tmp_path / "map.npz", **fields)
    with pytest.raises(SavedMapError, match="does not fit"):
        _load(tmp_path / "map.npz")
