"""The world table: where the sim's worlds come from, found by name. A new world is one module here (a `load`
function, and `houses` to list a folder's for the benchmark) and one row below; the sim's episode requests
and `lfg eval --world` read this table. The sim loads its worlds here, and so does the benchmark's oracle,
which may read the truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from services.sim.worlds import gibson_maps, house_files, procedural, rich
from services.sim.worlds.base import LoadedWorld, WorldRequestError


@dataclass(frozen=True)
class WorldKind:
    # (house name or path, seed, data folder) -> the world; raises WorldRequestError for one that cannot be had
    load: Callable[[str | None, int, Path], LoadedWorld]
    # the houses of a folder in a stable order (for the benchmark); None: the seed makes the house
    houses: Callable[[Path], list[str]] | None = None
    house_files: str = ""  # what `houses` looks for, for messages


WORLDS: dict[str, WorldKind] = {
    "procedural": WorldKind(procedural.load),
    "gibson": WorldKind(gibson_maps.load, gibson_maps.houses, "*.npz"),
    "file": WorldKind(house_files.load, house_files.houses, "house *.json"),
    "rich": WorldKind(rich.load),
}


def world_kind(name: str) -> WorldKind:
    try:
        return WORLDS[name]
    except KeyError:
        raise WorldRequestError(f"unknown world kind {name!r}; known: {', '.join(WORLDS)}") from None


def load_world(kind: str, house: str | None, seed: int, data_dir: Path) -> LoadedWorld:
    """(house name, world, stored episodes; [] when episodes are to be generated from the seed)."""
    return world_kind(kind).load(house, seed, data_dir)


def seeded(kind: str) -> bool:
    """Whether the seed makes the house itself, rather than naming episodes in it."""
    return world_kind(kind).houses is None
