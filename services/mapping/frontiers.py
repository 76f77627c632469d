"""Frontiers of the occupancy grid (docs/method.md, "Mapping"; the paper's getFrontier(obstacleMap)).

A frontier cell is a FREE cell 4-adjacent to an UNKNOWN one. Frontier cells are grouped into
8-connected frontiers, tiny groups (sensor noise, gaps between wall cells) are dropped, and
every frontier keeps a bounded, evenly subsampled list of its cells for the wire.
Cells beyond the grid's border do not count as UNKNOWN: space the map cannot hold cannot be
explored.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from shared.geometry import GridSpec

from .grid import FREE, UNKNOWN, GridShapeError, MappingInputError

DEFAULT_MIN_SIZE_CELLS = 8
DEFAULT_MAX_CELLS_PER_FRONTIER = 256

# 4-neighbourhood: a FREE cell with an UNKNOWN cell above, below, left or right of it.
_FOUR_NEIGHBOURS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=np.uint8)


@dataclass(frozen=True, eq=False)
class Frontier:
    """One connected frontier: its cells (row, col; possibly subsampled), centroid and full size."""

    id: int
    cells: np.ndarray  # int32 [N, 2] (row, col), N <= max_cells_per_frontier
    centroid_xy: tuple[float, float]  # metres, mean over all of its cells (may lie off a curved frontier)
    size_cells: int  # number of cells before subsampling


def _even_subsample(count: int, keep: int) -> np.ndarray:
    """Indices of ``keep`` of ``count`` items, evenly spread and including both ends."""
    if count <= keep:
        return np.arange(count)
    return np.round(np.linspace(0.0, count - 1, keep)).astype(np.int64)


def extract_frontiers(
    cells: np.ndarray,
    spec: GridSpec,
    min_size_cells: int = DEFAULT_MIN_SIZE_CELLS,
    max_cells_per_frontier: int = DEFAULT_MAX_CELLS_PER_FRONTIER,
) -> list[Frontier]:
    """Frontiers of an occupancy grid, largest first (ties: centroid x, then y), ids 0..n-1."""
    if cells.ndim != 2 or cells.shape != spec.shape or cells.dtype != np.uint8:
        raise GridShapeError(
            f"cells must be uint8 of shape {spec.shape}, got {cells.dtype} of shape {cells.shape}"
        )
    if min_size_cells < 1 or max_cells_per_frontier < 1:
        raise MappingInputError(
            f"min_size_cells and max_cells_per_frontier must be >= 1, got {min_size_cells}, {max_cells_per_frontier}"
        )
    known = cells != UNKNOWN
    known_rows = np.flatnonzero(known.any(axis=1))
    if known_rows.size == 0:
        return []
    known_cols = np.flatnonzero(known.any(axis=0))
    # Crop to the known cells plus a one-cell margin (unknown by construction) to keep this
    # proportional to the explored area rather than to the whole grid.
    row0 = max(int(known_rows[0]) - 1, 0)
    row1 = min(int(known_rows[-1]) + 2, spec.rows)
    col0 = max(int(known_cols[0]) - 1, 0)
    col1 = min(int(known_cols[-1]) + 2, spec.cols)
    window = cells[row0:row1, col0:col1]

    unknown = (window == UNKNOWN).astype(np.uint8)
    # cv2.dilate's default border never counts as set, so the grid edge is not UNKNOWN.
    near_unknown = cv2.dilate(unknown, _FOUR_NEIGHBOURS)
    frontier_mask = ((window == FREE) & (near_unknown == 1)).astype(np.uint8)
    # connectedComponents + findNonZero + bincount: several times faster than
    # connectedComponentsWithStats and numpy.nonzero on a few hundred cells a side.
    points = cv2.findNonZero(frontier_mask)  # (col, row) pairs in row-major order, None if empty
    if points is None:
        return []
    _, labels = cv2.connectedComponents(frontier_mask, connectivity=8, ltype=cv2.CV_32S)
    points = points.reshape(-1, 2).astype(np.int64)
    cols = points[:, 0]
    rows = points[:, 1]
    component = labels[rows, cols]
    sizes = np.bincount(component)
    kept = np.flatnonzero(sizes >= min_size_cells)
    kept = kept[kept > 0]  # label 0 is the background
    if kept.size == 0:
        return []
    mean_col = np.bincount(component, weights=cols)[kept] / sizes[kept]
    mean_row = np.bincount(component, weights=rows)[kept] / sizes[kept]
    centre_x = spec.origin_x_m + (mean_col + col0 + 0.5) * spec.cell_m
    centre_y = spec.origin_y_m + (mean_row + row0 + 0.5) * spec.cell_m
    ranking = np.lexsort((centre_y, centre_x, -sizes[kept]))

    # Frontier cells grouped by component, each group kept in row-major order (stable sort).
    order = np.argsort(component, kind="stable")
    starts = np.searchsorted(component[order], kept)

    frontiers: list[Frontier] = []
    for frontier_id, k in enumerate(ranking):
        size = int(sizes[kept[k]])
        members = order[starts[k] : starts[k] + size][_even_subsample(size, max_cells_per_frontier)]
        frontier_cells = np.stack((rows[members] + row0, cols[members] + col0), axis=1).astype(np.int32)
        frontiers.append(
            Frontier(
                id=frontier_id,
                cells=frontier_cells,
                centroid_xy=(float(centre_x[k]), float(centre_y[k])),
                size_cells=size,
            )
        )
    return frontiers
