"""ObjectNav episodes on a World: ground-truth goal distances, episode generation and metrics (docs/simulator.md,
"The success rule").

Success rule implemented here: the agent calls STOP with its centre within SUCCESS_RADIUS_M = 1.0 m
(Euclidean, on the floor plane) of a cell of a goal instance. Given the robot's camera, a goal instance is
an instance of the goal category that the camera sees well enough to detect (VIEW_MIN_PIXELS, with depth)
from at least one navigable cell within that radius: Habitat's view points, checked per instance rather
than per stopping cell. Without a camera every instance counts (hand-made test worlds). Geodesic distances
run over the navigable cells, 8-connected, to the nearest success cell: a navigable cell whose centre lies
within the radius of a goal instance's footprint. SPL and Soft SPL follow habitat-lab's definitions.

Why the camera matters: a map may wall an object in on every side (the Gibson maps do so with about a
fifth of their goal-category objects; docs/simulator.md, "The success rule"). No frame ever shows such an
object, so without the check an episode could ask for an object nobody can find, and SPL would measure
paths against a shortcut to an object that cannot be seen.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import cv2
import numpy as np
import skimage.graph
from scipy.spatial import cKDTree

from services.sim.house import EpisodeSpec
from services.sim.render import Renderer
from services.sim.world import NO_ROOM, World
from shared.config import EPISODE_GEODESIC_RANGE_M, PerceptionSettings
from shared.geometry import CameraModel, Pose2D

GOAL_CATEGORIES = ("chair", "couch", "potted plant", "bed", "toilet", "tv")
SUCCESS_RADIUS_M = 1.0
MIN_GEODESIC_M, MAX_GEODESIC_M = EPISODE_GEODESIC_RANGE_M
# Fewer pixels than the perception service's default detection threshold are never a detection.
VIEW_MIN_PIXELS = PerceptionSettings.model_fields["min_mask_px"].default
# Frames rendered per instance at most when looking for a view point (spread over its candidate cells).
MAX_VIEW_PROBES = 256

_viewable_cache: weakref.WeakKeyDictionary[World, dict[tuple, frozenset[int]]] = weakref.WeakKeyDictionary()


class EpisodeError(ValueError):
    """An episode cannot be made or checked on a world (no goal, unreachable goal, bad start)."""


def _within_m(mask: np.ndarray, cell_m: float, radius_m: float) -> np.ndarray:
    """Cells whose centre lies within `radius_m` of a cell centre of `mask`."""
    dist_cells = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist_cells * cell_m <= radius_m + 1e-9


def viewable_instances(world: World, category: str, camera: CameraModel,
                       success_radius_m: float = SUCCESS_RADIUS_M, min_pixels: int = VIEW_MIN_PIXELS) -> frozenset[int]:
    """Ids of the `category` instances the camera sees with >= `min_pixels` pixels (some with a depth reading)
    from some navigable cell within `success_radius_m`, facing the instance's nearest cell.

    At most MAX_VIEW_PROBES cells are tried per instance, spread evenly over the candidates. Cached per world.
    """
    key = (category, camera, success_radius_m, min_pixels)
    cached = _viewable_cache.setdefault(world, {})
    if key in cached:
        return cached[key]
    renderer: Renderer | None = None
    seen: set[int] = set()
    for obj in sorted(world.instances.values(), key=lambda o: o.id):
        if obj.category != category:
            continue
        footprint = world.surface == obj.id
        probe_rows, probe_cols = np.nonzero(world.navigable & _within_m(footprint, world.grid.cell_m, success_radius_m))
        if probe_rows.size == 0:
            continue
        renderer = renderer or Renderer(world, camera)
        foot_rows, foot_cols = np.nonzero(footprint)
        foot_x, foot_y = world.grid.cell_to_world(foot_rows, foot_cols)
        footprint_points = cKDTree(np.column_stack([foot_x, foot_y]))
        stride = max(1, math.ceil(probe_rows.size / MAX_VIEW_PROBES))
        probe_x, probe_y = world.grid.cell_to_world(probe_rows[::stride], probe_cols[::stride])
        _, nearest = footprint_points.query(np.column_stack([probe_x, probe_y]))
        for x, y, k in zip(probe_x, probe_y, nearest):
            frame = renderer.render(Pose2D(float(x), float(y), math.atan2(foot_y[k] - y, foot_x[k] - x)))
            pixels = frame.semantic == obj.id
            if np.count_nonzero(pixels) >= min_pixels and np.any(frame.depth[pixels] > 0.0):
                seen.add(obj.id)
                break
    cached[key] = frozenset(seen)
    return cached[key]


def goal_mask(world: World, category: str, camera: CameraModel | None = None,
              success_radius_m: float = SUCCESS_RADIUS_M) -> np.ndarray:
    """Cells of the goal instances of `category`: all its instances, or with a camera the viewable ones."""
    if camera is None:
        return world.category_mask(category)
    ids = viewable_instances(world, category, camera, success_radius_m)
    return np.isin(world.surface, sorted(ids)) if ids else np.zeros(world.grid.shape, dtype=bool)


def _goal_cells(world: World, category: str, camera: CameraModel | None, success_radius_m: float) -> np.ndarray:
    mask = goal_mask(world, category, camera, success_radius_m)
    if not mask.any():
        seeable = " that a robot can see from the floor" if world.category_mask(category).any() else ""
        raise EpisodeError(f"world {world.name!r} has no instance of {category!r}{seeable}")
    return mask


def success_cells(world: World, category: str, success_radius_m: float = SUCCESS_RADIUS_M,
                  camera: CameraModel | None = None) -> np.ndarray:
    """Navigable cells whose centre lies within `success_radius_m` of a goal cell's centre."""
    goal = _goal_cells(world, category, camera, success_radius_m)
    return world.navigable & _within_m(goal, world.grid.cell_m, success_radius_m)


def goal_distance_field(world: World, category: str, success_radius_m: float = SUCCESS_RADIUS_M,
                        camera: CameraModel | None = None) -> np.ndarray:
    """Geodesic distance (m) over navigable cells to the nearest success cell; inf where unreachable."""
    starts = success_cells(world, category, success_radius_m, camera)
    field = np.full(world.grid.shape, np.inf, dtype=np.float32)
    if not starts.any():
        return field
    costs = np.where(world.navigable, 1.0, np.inf)
    cumulative, _ = skimage.graph.MCP_Geometric(costs, fully_connected=True).find_costs(np.argwhere(starts))
    reached = world.navigable & np.isfinite(cumulative)
    field[reached] = cumulative[reached] * world.grid.cell_m
    return field


@dataclass(frozen=True, eq=False)
class EpisodeTruth:
    """Simulator-side ground truth of one episode's goal, for metrics only (never shown to the agent)."""

    world: World
    category: str
    distance_field_m: np.ndarray
    success_radius_m: float
    goal_points: cKDTree

    @classmethod
    def build(cls, world: World, category: str, success_radius_m: float = SUCCESS_RADIUS_M,
              camera: CameraModel | None = None) -> "EpisodeTruth":
        goal = _goal_cells(world, category, camera, success_radius_m)
        rows, cols = np.nonzero(goal)
        xs, ys = world.grid.cell_to_world(rows, cols)
        return cls(world=world, category=category,
                   distance_field_m=goal_distance_field(world, category, success_radius_m, camera),
                   success_radius_m=success_radius_m, goal_points=cKDTree(np.column_stack([xs, ys])))

    def geodesic_to_goal(self, pose: Pose2D) -> float:
        """Geodesic distance (m) from the pose's cell to the nearest success cell (inf off the grid or cut off)."""
        row, col = (int(v) for v in self.world.grid.world_to_cell(pose.x_m, pose.y_m))
        if not self.world.grid.contains(row, col):
            return math.inf
        return float(self.distance_field_m[row, col])

    def euclidean_to_goal(self, pose: Pose2D) -> float:
        """Straight-line distance (m) from the agent's centre to the nearest goal cell centre."""
        distance, _ = self.goal_points.query([pose.x_m, pose.y_m])
        return float(distance)

    def is_success(self, pose: Pose2D) -> bool:
        """Whether STOP at this pose succeeds (the module's success rule)."""
        return self.euclidean_to_goal(pose) <= self.success_radius_m + 1e-9


def generate_episode(world: World, seed: int, episode_id: str, categories=GOAL_CATEGORIES,
                     min_geodesic_m: float = MIN_GEODESIC_M, max_geodesic_m: float = MAX_GEODESIC_M,
                     success_radius_m: float = SUCCESS_RADIUS_M, camera: CameraModel | None = None) -> EpisodeSpec:
    """A random episode, deterministic per seed: a goal category with a goal instance (see the module
    docstring), a start at a navigable cell's centre whose geodesic distance to the goal is finite and within
    [min, max] (so not already a success) and, in worlds with rooms, outside the goal's rooms where possible,
    and a uniformly random heading.

    The categories are drawn from all those present, seen or not, and one without a goal instance is passed
    over, so a world whose objects can all be seen gets the same episodes with or without a camera."""
    if not 0.0 < min_geodesic_m <= max_geodesic_m:
        raise ValueError(f"need 0 < min_geodesic_m <= max_geodesic_m, got {min_geodesic_m}, {max_geodesic_m}")
    rng = np.random.default_rng(seed)
    present = world.categories()
    candidates = [c for c in dict.fromkeys(categories) if c in present]
    for index in rng.permutation(len(candidates)):
        category = candidates[int(index)]
        goal = goal_mask(world, category, camera, success_radius_m)
        if not goal.any():
            continue
        field = goal_distance_field(world, category, success_radius_m, camera)
        allowed = world.navigable & (field >= min_geodesic_m) & (field <= max_geodesic_m)
        # Where the world has rooms, start outside every room holding the goal (when possible): a goal in
        # the start room leaves nothing to search for, and no room for semantics to help.
        goal_rooms = np.setdiff1d(np.unique(world.room_of_cell[goal]), [NO_ROOM])
        elsewhere = allowed & ~np.isin(world.room_of_cell, goal_rooms)
        starts = np.argwhere(elsewhere if elsewhere.any() else allowed)
        if len(starts) == 0:
            continue
        row, col = starts[rng.integers(len(starts))]
        x, y = world.grid.cell_to_world(row, col)
        heading = float(rng.uniform(-math.pi, math.pi))
        return EpisodeSpec(episode_id=episode_id, start=(float(x), float(y)), heading_rad=heading,
                           object_category=category)
    raise EpisodeError(
        f"world {world.name!r} has no valid episode: goal categories present {sorted(candidates)} of "
        f"{list(categories)}, none with a goal instance and a navigable start {min_geodesic_m}-{max_geodesic_m} m "
        "from it")


def check_episode(world: World, episode: EpisodeSpec, success_radius_m: float = SUCCESS_RADIUS_M,
                  camera: CameraModel | None = None) -> None:
    """Raise EpisodeError unless the start is navigable and a goal instance is present and reachable."""
    x, y = episode.start
    if not world.is_navigable_point(x, y):
        raise EpisodeError(f"episode {episode.episode_id!r}: start ({x:.2f}, {y:.2f}) is not navigable "
                           f"in world {world.name!r}")
    try:
        truth = EpisodeTruth.build(world, episode.object_category, success_radius_m, camera)
    except EpisodeError as exc:
        raise EpisodeError(f"episode {episode.episode_id!r}: {exc}") from None
    if not math.isfinite(truth.geodesic_to_goal(Pose2D(x, y, episode.heading_rad))):
        raise EpisodeError(f"episode {episode.episode_id!r}: no {episode.object_category!r} is reachable "
                           f"from the start ({x:.2f}, {y:.2f})")


def spl(success: bool, shortest_m: float, travelled_m: float) -> float:
    """Success weighted by Path Length (habitat-lab): S * l / max(l, p)."""
    if shortest_m < 0.0 or travelled_m < 0.0:
        raise ValueError(f"path lengths must be >= 0, got shortest {shortest_m}, travelled {travelled_m}")
    if not success:
        return 0.0
    longest = max(shortest_m, travelled_m)
    return 1.0 if longest == 0.0 else shortest_m / longest


def soft_spl(dtg_end_m: float, dtg_start_m: float, shortest_m: float, travelled_m: float) -> float:
    """Soft SPL (habitat-lab): SPL with S replaced by max(0, 1 - d_T / d_0), d = distance to goal."""
    if min(dtg_end_m, dtg_start_m, shortest_m, travelled_m) < 0.0:
        raise ValueError("distances must be >= 0, got "
                         f"{dtg_end_m}, {dtg_start_m}, {shortest_m}, {travelled_m}")
    soft_success = 1.0 if dtg_start_m == 0.0 else max(0.0, 1.0 - dtg_end_m / dtg_start_m)
    longest = max(shortest_m, travelled_m)
    return soft_success if longest == 0.0 else soft_success * shortest_m / longest
