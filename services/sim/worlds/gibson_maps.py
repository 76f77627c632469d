"""The Gibson semantic maps (services/sim/gibson.py): `DIR/<Scene>.npz`, with Habitat episodes where a file
of them lies beside the map (`<Scene>.episodes.json`, or Habitat's `<Scene>_episodes.json.gz`, also in
`DIR/content/`)."""

from __future__ import annotations

from pathlib import Path

from services.sim.gibson import (
    GibsonMapError,
    gibson_map_frame,
    habitat_episodes_path,
    load_gibson_world,
    load_habitat_episodes,
)
from services.sim.worlds.base import LoadedWorld, WorldRequestError


def load(house: str | None, seed: int, data_dir: Path) -> LoadedWorld:
    if not house or "/" in house or house.startswith("."):
        raise WorldRequestError(f"gibson house must be a scene name, got {house!r}")
    path = data_dir / f"{house}.npz"
    if not path.is_file():
        raise WorldRequestError(f"no Gibson map {path} (set LFG_SIM_GIBSON_DIR)")
    episodes_file = habitat_episodes_path(path)
    try:
        episodes = load_habitat_episodes(episodes_file, *gibson_map_frame(path)) if episodes_file else []
        return LoadedWorld(house, load_gibson_world(path), episodes)
    except GibsonMapError as exc:
        raise WorldRequestError(str(exc)) from None


def houses(folder: Path) -> list[str]:
    return sorted(p.stem for p in folder.glob("*.npz"))
