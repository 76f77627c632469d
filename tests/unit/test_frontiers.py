"""Frontier extraction (services/mapping/frontiers.py)."""

from __future__ import annotations

import numpy as np
import pytest

from services.mapping.frontiers import Frontier, extract_frontiers
from services.mapping.grid import FREE, OCCUPIED, UNKNOWN, GridShapeError
from shared.geometry import GridSpec

SPEC = GridSpec(origin_x_m=-5.0, origin_y_m=-5.0, cell_m=0.05, rows=200, cols=200)


def blank() -> np.ndarray:
    return np.full(SPEC.shape, UNKNOWN, dtype=np.uint8)


def walled_room(row0: int, row1: int, col0: int, col1: int) -> np.ndarray:
    """FREE room rows [row0, row1) x cols [col0, col1) inside a one-cell OCCUPIED wall."""
    cells = blank()
    cells[row0 - 1 : row1 + 1, col0 - 1 : col1 + 1] = OCCUPIED
    cells[row0:row1, col0:col1] = FREE
    return cells


def test_frontier_next_to_unknown_is_found_at_the_boundary() -> None:
    cells = blank()
    cells[50:150, 40:100] = FREE  # a free block with unknown space all around
    frontiers = extract_frontiers(cells, SPEC)
    assert len(frontiers) == 1  # the ring around the free block is one 8-connected frontier
    ring = frontiers[0]
    assert ring.size_cells == 2 * 100 + 2 * 60 - 4
    cells_set = {tuple(rc) for rc in ring.cells.tolist()}
    assert all(c == 99 or c == 40 or r in (50, 149) for r, c in cells_set)
    x, y = SPEC.cell_to_world(99.5, 69.5)  # (row, col) of the block's centre
    assert ring.centroid_xy == pytest.approx((float(x), float(y)))


def test_frontier_of_an_open_side_lies_on_that_side() -> None:
    cells = walled_room(50, 150, 40, 100)
    cells[50:150, 100] = FREE  # open the east wall onto unknown space
    frontiers = extract_frontiers(cells, SPEC)
    assert len(frontiers) == 1
    assert set(frontiers[0].cells[:, 1].tolist()) == {100}
    assert frontiers[0].size_cells == 100
    x, y = SPEC.cell_to_world(99.5, 100)
    assert frontiers[0].centroid_xy == pytest.approx((float(x), float(y)))


def test_fully_enclosed_free_room_has_no_frontier() -> None:
    assert extract_frontiers(walled_room(50, 150, 40, 100), SPEC) == []


def test_unknown_grid_has_no_frontier() -> None:
    assert extract_frontiers(blank(), SPEC) == []


def test_tiny_frontier_groups_are_dropped() -> None:
    cells = walled_room(50, 150, 40, 100)
    cells[60:63, 100] = FREE  # a three-cell gap in the east wall
    assert extract_frontiers(cells, SPEC, min_size_cells=8) == []
    kept = extract_frontiers(cells, SPEC, min_size_cells=3)
    assert len(kept) == 1 and kept[0].size_cells == 3


def test_two_separated_frontiers_are_found_separately_and_ordered_by_size() -> None:
    cells = walled_room(50, 150, 40, 100)
    cells[60:80, 39] = FREE  # west opening, 20 cells
    cells[100:140, 100] = FREE  # east opening, 40 cells
    frontiers = extract_frontiers(cells, SPEC)
    assert [f.id for f in frontiers] == [0, 1]
    assert [f.size_cells for f in frontiers] == [40, 20]
    assert set(frontiers[0].cells[:, 1].tolist()) == {100}
    assert set(frontiers[1].cells[:, 1].tolist()) == {39}
    assert frontiers[0].centroid_xy[0] > frontiers[1].centroid_xy[0]


def test_equal_sized_frontiers_are_ordered_by_centroid() -> None:
    cells = walled_room(50, 150, 40, 100)
    cells[100:120, 100] = FREE  # east
    cells[60:80, 39] = FREE  # west
    first, second = extract_frontiers(cells, SPEC)
    assert first.size_cells == second.size_cells == 20
    assert first.centroid_xy[0] < second.centroid_xy[0]


def test_free_cell_only_diagonal_to_unknown_is_not_a_frontier() -> None:
    cells = np.full(SPEC.shape, OCCUPIED, dtype=np.uint8)
    cells[100:110, 100:110] = FREE
    cells[99, 99] = UNKNOWN  # touches the room's corner cell (100, 100) only diagonally
    assert extract_frontiers(cells, SPEC, min_size_cells=1) == []
    cells[99, 100] = UNKNOWN  # now 4-adjacent to (100, 100)
    (corner,) = extract_frontiers(cells, SPEC, min_size_cells=1)
    assert corner.cells.tolist() == [[100, 100]]


def test_free_cells_on_the_grid_edge_are_not_frontiers() -> None:
    cells = np.full(SPEC.shape, FREE, dtype=np.uint8)  # all known: nothing borders unknown space
    assert extract_frontiers(cells, SPEC, min_size_cells=1) == []


def test_long_frontier_is_subsampled_evenly_and_deterministically() -> None:
    cells = blank()
    cells[0:200, 0:100] = FREE  # west half known: a 200-cell frontier on column 99
    first = extract_frontiers(cells, SPEC, max_cells_per_frontier=50)
    again = extract_frontiers(cells.copy(), SPEC, max_cells_per_frontier=50)
    (frontier,) = first
    assert frontier.size_cells == 200
    assert frontier.cells.shape == (50, 2) and frontier.cells.dtype == np.int32
    rows = frontier.cells[:, 0]
    assert rows[0] == 0 and rows[-1] == 199
    assert np.all(np.diff(rows) >= 3) and np.all(np.diff(rows) <= 5)
    np.testing.assert_array_equal(frontier.cells, again[0].cells)


def test_frontier_is_immutable() -> None:
    cells = walled_room(50, 150, 40, 100)
    cells[50:150, 100] = FREE
    (frontier,) = extract_frontiers(cells, SPEC)
    assert isinstance(frontier, Frontier)
    with pytest.raises(AttributeError):
        frontier.id = 3  # type: ignore[misc]


def test_cells_not_matching_the_spec_are_rejected() -> None:
    with pytest.raises(GridShapeError):
        extract_frontiers(np.zeros((10, 10), dtype=np.uint8), SPEC)
    with pytest.raises(GridShapeError):
        extract_frontiers(blank().astype(np.int16), SPEC)
