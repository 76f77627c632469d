"""One episode's map, and the file that keeps it across a restart of the mapping service.

The file is a plain .npz (no pickled objects), written whole after every mapped frame: a crash leaves
the previous file or the new one, never half of one. Only the known box is stored; every cell outside
it is UNKNOWN by construction.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.files import write_whole
from shared.geometry import GridSpec

from .grid import MappingInputError, OccupancyGrid
from .instances import InstanceMap

_FORMAT = 1


class SavedMapError(MappingInputError):
    """A saved map that cannot be read back."""


@dataclass
class EpisodeMap:
    """Everything mapped in one episode."""

    episode_id: str
    grid: OccupancyGrid
    instances: InstanceMap
    known_box: tuple[int, int, int, int]  # row0, row1, col0, col1 (exclusive ends) that may hold known cells
    goal: str | None = None
    steps: int = 0
    last_frame_id: int = -1


def save_map(m: EpisodeMap, path: Path) -> None:
    spec = m.grid.spec
    r0, r1, c0, c1 = m.known_box
    buffer = io.BytesIO()
    np.savez(buffer, format=np.array([_FORMAT]), episode_id=np.array(m.episode_id), goal=np.array(m.goal or ""),
             counters=np.array([m.steps, m.last_frame_id], dtype=np.int64),
             spec=np.array([spec.origin_x_m, spec.origin_y_m, spec.cell_m, spec.rows, spec.cols], dtype=float),
             known_box=np.array(m.known_box, dtype=np.int64), window=m.grid.cells[r0:max(r0, r1), c0:max(c0, c1)],
             **{f"instances_{k}": v for k, v in m.instances.to_columns().items()})
    write_whole(path, buffer.getvalue())


def load_map(path: Path, *, merge_radius_m: float, cell_m: float, cells_per_side: int) -> EpisodeMap:
    """The map ``save_map`` wrote with the same grid settings; SavedMapError for anything else."""
    try:
        with np.load(path, allow_pickle=False) as saved:
            fields = {name: saved[name] for name in saved.files}
        if int(fields["format"][0]) != _FORMAT:
            raise SavedMapError(f"saved map format {int(fields['format'][0])} is not {_FORMAT}")
        origin_x, origin_y, saved_cell_m, rows, cols = (float(v) for v in fields["spec"])
        if (saved_cell_m, rows, cols) != (cell_m, cells_per_side, cells_per_side):
            raise SavedMapError(f"saved map has {int(rows)}x{int(cols)} cells of {saved_cell_m} m, the settings "
                                f"ask for {cells_per_side}x{cells_per_side} of {cell_m} m")
        spec = GridSpec(origin_x, origin_y, cell_m, cells_per_side, cells_per_side)
        r0, r1, c0, c1 = (int(v) for v in fields["known_box"])
        window = fields["window"]
        grid = OccupancyGrid(spec)
        if window.dtype != grid.cells.dtype or not (0 <= r0 and r1 <= spec.rows and 0 <= c0 and c1 <= spec.cols) \
                or window.shape != (max(0, r1 - r0), max(0, c1 - c0)):
            raise SavedMapError(f"saved window {window.shape} {window.dtype} does not fit its box {(r0, r1, c0, c1)}")
        grid.cells[r0:max(r0, r1), c0:max(c0, c1)] = window
        instances = InstanceMap.from_columns({k.removeprefix("instances_"): v for k, v in fields.items()
                                              if k.startswith("instances_")}, merge_radius_m)
        steps, last_frame_id = (int(v) for v in fields["counters"])
        return EpisodeMap(str(fields["episode_id"]), grid, instances, (r0, r1, c0, c1),
                          goal=str(fields["goal"]) or None, steps=steps, last_frame_id=last_frame_id)
    except SavedMapError:
        raise
    except (OSError, EOFError, ValueError, KeyError, IndexError, TypeError, zipfile.BadZipFile) as exc:
        raise SavedMapError(f"{path}: not a saved map ({type(exc).__name__}: {str(exc)[:200]})") from None
