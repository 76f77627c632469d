"""Where worlds come from: a seed, a Gibson map, or an lfg-house/1 file, with the episodes stored beside
it. The sim loads its worlds here, and so does the benchmark's oracle, which may read the truth."""

from __future__ import annotations

from pathlib import Path

from services.sim.generator import generate_house
from services.sim.gibson import GibsonMapError, gibson_map_frame, load_gibson_world, load_habitat_episodes
from services.sim.house import EpisodeSpec, episodes_path_for, load_episodes, load_house
from services.sim.world import World, world_from_house


class WorldRequestError(ValueError):
    """A world that does not exist or may not be named that way."""


def load_world(world: str, house: str | None, seed: int, gibson_dir: Path) -> tuple[str, World, list[EpisodeSpec]]:
    """(house name, world, stored episodes; [] when episodes are to be generated from the seed)."""
    try:
        return _load_world(world, house, seed, gibson_dir)
    except GibsonMapError as exc:
        raise WorldRequestError(str(exc)) from None


def _load_world(world: str, house: str | None, seed: int, gibson_dir: Path) -> tuple[str, World, list[EpisodeSpec]]:
    if world == "procedural":
        generated = generate_house(seed)
        return generated.name, world_from_house(generated), []
    if world == "gibson":
        if not house or "/" in house or house.startswith("."):
            raise WorldRequestError(f"gibson house must be a scene name, got {house!r}")
        path = gibson_dir / f"{house}.npz"
        if not path.is_file():
            raise WorldRequestError(f"no Gibson map {path} (set LFG_SIM_GIBSON_DIR)")
        episodes_file = path.with_name(f"{house}.episodes.json")
        episodes = load_habitat_episodes(episodes_file, *gibson_map_frame(path)) if episodes_file.is_file() else []
        return house, load_gibson_world(path), episodes
    if world == "file":
        path = Path(house or "")
        if not path.is_file():
            raise WorldRequestError(f"no house file {path}")
        loaded = load_house(path)
        episodes_file = episodes_path_for(path)
        episodes = load_episodes(episodes_file) if episodes_file.is_file() else []
        return loaded.name, world_from_house(loaded), episodes
    raise WorldRequestError(f"unknown world kind {world!r}")
