"""`lfg-house/1` JSON files (services/sim/house.py), named by path, with their episodes in `H.episodes.json`."""

from __future__ import annotations

from pathlib import Path

from services.sim.house import episodes_path_for, load_episodes, load_house
from services.sim.world import world_from_house
from services.sim.worlds.base import LoadedWorld, WorldRequestError


def load(house: str | None, seed: int, data_dir: Path) -> LoadedWorld:
    path = Path(house or "")
    if not path.is_file():
        raise WorldRequestError(f"no house file {path}")
    loaded = load_house(path)
    episodes_file = episodes_path_for(path)
    episodes = load_episodes(episodes_file) if episodes_file.is_file() else []
    return LoadedWorld(loaded.name, world_from_house(loaded), episodes)


def houses(folder: Path) -> list[str]:
    return sorted(str(p.resolve()) for p in folder.glob("*.json") if not p.name.endswith(".episodes.json"))
