"""`lfg gibson import`: SemExp's released Gibson semantic maps (`<split>_info.pbz2`) as the maps the sim reads.

SemExp ships each split's maps as one bz2-compressed pickle: {scene: {floor: {"floor_height", "sem_map"
[16, H, W] at 5 cm, channel 0 the navigable floor, 1-15 the object categories, "origin" [2] in cm}}}. A
pickle can run any code, so it is read with an unpickler that builds only numpy arrays, dtypes and scalars
and the plain containers; anything else refuses the file. Each floor becomes `<Scene>.npz` (`<Scene>-f<k>.npz`
where a scene has several floors), in the format of services/sim/gibson.py.
"""

from __future__ import annotations

import bz2
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from services.sim.gibson import GIBSON_CELL_CM, gibson_categories

# (module, name) pairs the unpickler may build: numpy's array reconstruction under its 1.x and 2.x names
_ALLOWED = {(module, name) for module in ("numpy.core.multiarray", "numpy._core.multiarray")
            for name in ("_reconstruct", "scalar")} | {("numpy", "ndarray"), ("numpy", "dtype"),
                                                       ("collections", "OrderedDict")}
MAX_UNPACKED_BYTES = 4_000_000_000  # a whole split's maps are a few hundred MB unpacked


class GibsonImportError(ValueError):
    """The file is not SemExp's semantic-map info (or holds something other than arrays and containers)."""


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise GibsonImportError(f"the file asks to build {module}.{name}; only numpy arrays are read from it")


class _Bounded:
    """A file object that refuses to give more than `limit` bytes (a bz2 bomb stops here)."""

    def __init__(self, raw: Any, limit: int) -> None:
        self.raw, self.left = raw, limit

    def _count(self, size: int) -> None:
        self.left -= size
        if self.left < 0:
            raise GibsonImportError(f"more than {MAX_UNPACKED_BYTES / 1e9:g} GB once unpacked")

    def read(self, size: int = -1) -> bytes:
        data = self.raw.read(size)
        self._count(len(data))
        return data

    def readline(self) -> bytes:
        data = self.raw.readline()
        self._count(len(data))
        return data

    def readinto(self, buffer: Any) -> int:
        count = self.raw.readinto(buffer)
        self._count(count)
        return count


def read_semexp_info(path: Path) -> dict[str, dict[int, dict[str, Any]]]:
    try:
        with bz2.open(path, "rb") as raw:
            info = _ArraysOnly(_Bounded(raw, MAX_UNPACKED_BYTES)).load()
    except (OSError, EOFError, pickle.UnpicklingError, ValueError) as exc:
        if isinstance(exc, GibsonImportError):
            raise GibsonImportError(f"{path}: {exc}") from None
        raise GibsonImportError(f"{path}: not a bz2 pickle of SemExp's maps ({type(exc).__name__}: {exc})") from None
    if not isinstance(info, dict) or not all(isinstance(f, dict) for f in info.values()):
        raise GibsonImportError(f"{path}: expected {{scene: {{floor: {{...}}}}}}, got {type(info).__name__}")
    return info


def floor_arrays(scene: str, floor: Any, entry: Any) -> dict[str, np.ndarray]:
    """One floor as the sim's npz arrays; a floor that is not a SemExp map says what is wrong."""
    where = f"{scene} floor {floor}"
    if not isinstance(entry, dict) or "sem_map" not in entry or "origin" not in entry:
        raise GibsonImportError(f"{where}: needs 'sem_map' and 'origin'")
    sem_map = np.asarray(entry["sem_map"])
    channels = 1 + len(gibson_categories())
    if sem_map.ndim != 3 or sem_map.shape[0] != channels:
        raise GibsonImportError(f"{where}: sem_map must be [{channels}, H, W], got {list(sem_map.shape)}")
    origin = np.asarray(entry["origin"], dtype=np.float64).reshape(-1)
    if origin.size != 2 or not np.isfinite(origin).all():
        raise GibsonImportError(f"{where}: origin must be 2 finite numbers (cm)")
    return {"sem_map": (sem_map > 0).astype(np.uint8), "origin_cm": origin,
            "floor_height_m": np.float64(entry.get("floor_height", 0.0)), "cell_cm": np.int64(GIBSON_CELL_CM)}


def import_semexp_info(path: Path, out_dir: Path, scenes: set[str] | None = None) -> list[Path]:
    """Write every floor of every scene (or of `scenes`) as an npz; returns the files written."""
    info = read_semexp_info(path)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for scene in sorted(info):
        if scenes is not None and scene not in scenes:
            continue
        floors = info[scene]
        for floor in sorted(floors):
            name = scene if len(floors) == 1 else f"{scene}-f{floor}"
            target = out_dir / f"{name}.npz"
            np.savez_compressed(target, **floor_arrays(scene, floor, floors[floor]))
            written.append(target)
    if scenes is not None and not written:
        raise GibsonImportError(f"{path}: none of {sorted(scenes)} is in it (it has {len(info)} scenes)")
    return written
