"""Rich generated houses, with the statistics of real homes (services/sim/generator/rich.py): the seed makes the
house; episodes come from the seed too."""

from __future__ import annotations

from pathlib import Path

from services.sim.generator.rich import generate_rich_house
from services.sim.world import world_from_house
from services.sim.worlds.base import LoadedWorld


def load(house: str | None, seed: int, data_dir: Path) -> LoadedWorld:
    generated = generate_rich_house(seed)
    return LoadedWorld(generated.name, world_from_house(generated), [])
