"""What a world loader returns, and the error for a world that cannot be had."""

from __future__ import annotations

from typing import NamedTuple

from services.sim.house import EpisodeSpec
from services.sim.world import World


class WorldRequestError(ValueError):
    """A world that does not exist or may not be named that way."""


class LoadedWorld(NamedTuple):
    name: str  # the house's name, which episode ids start with
    world: World
    episodes: list[EpisodeSpec]  # stored beside the house; [] when episodes are generated from the seed
