"""Egocentric RGB, depth and instance-id frames rendered from a World by column ray casting
(docs/simulator.md, "Rendering").

One ray per image column is marched through the 2-D raster at sub-cell steps; consecutive samples with the
same non-floor value form a surface segment (a wall, or an object with its height). A pixel row with
tan(elevation) t sees, at z-depth Z, the height camera.height_m + Z t (the same pinhole model that
`CameraModel.backproject` inverts, so a rendered pixel back-projects onto the surface it shows). A segment
covers a pixel where that height lies in [0, h] between the segment's entry and exit: on its front face at
the entry, or on its top face where a descending ray crosses h. The nearest covering segment wins;
otherwise a descending ray sees the floor at Z = height_m / -t, and an ascending one sees nothing.
Pixels farther than camera.max_depth_m see nothing (depth 0, semantic 0); pixels nearer than
camera.min_depth_m keep their semantic id and colour but read depth 0, as Habitat's depth sensor does.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from services.sim.world import FLOOR_ID, WALL_ID, World
from shared.geometry import CameraModel, Pose2D

MAX_SEGMENTS_PER_RAY = 6
_FAR_Z_M = np.float32(1e6)
FLOOR_RGB = (150, 140, 125)
WALL_RGB = (205, 200, 190)
NOTHING_RGB = (25, 25, 35)
# Distance shading: brightness falls linearly to this fraction at max depth.
FAR_BRIGHTNESS = 0.45
# Front faces are drawn a little darker than top faces, so object tops read as surfaces.
FRONT_FACE_BRIGHTNESS = 0.85


@dataclass(frozen=True, eq=False)
class RenderedFrame:
    """One camera frame: rgb uint8[H, W, 3], z-depth float32[H, W] in metres (0 = no reading), and
    semantic int32[H, W] holding the object instance id (0 for floor, wall or nothing)."""

    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray


def category_rgb(category: str) -> tuple[int, int, int]:
    """A fixed colour per category name, stable across runs and machines (not Python's salted hash())."""
    digest = hashlib.blake2b(category.encode("utf-8"), digest_size=3).digest()
    return tuple(int(40 + b * 190 // 255) for b in digest)  # type: ignore[return-value]


class Renderer:
    """Renders frames of one world through one camera; precomputes everything that does not depend on pose."""

    def __init__(self, world: World, camera: CameraModel, ray_step_m: float | None = None,
                 max_segments_per_ray: int = MAX_SEGMENTS_PER_RAY) -> None:
        if ray_step_m is None:
            ray_step_m = world.grid.cell_m / 2.0
        if ray_step_m <= 0.0:
            raise ValueError(f"ray_step_m must be positive, got {ray_step_m}")
        if max_segments_per_ray < 1:
            raise ValueError(f"max_segments_per_ray must be >= 1, got {max_segments_per_ray}")
        self.world = world
        self.camera = camera
        self._step_m = float(ray_step_m)
        self._max_segments = int(max_segments_per_ray)
        angles = camera.column_angles_rad()
        self._column_angles = angles
        self._cos_column = np.cos(angles).astype(np.float32)
        self._row_tangents = camera.row_tangents().astype(np.float32)
        # Horizontal range at which the outermost column reaches max z-depth.
        max_range_m = camera.max_depth_m / float(self._cos_column.min()) + self._step_m
        n_samples = int(math.ceil(max_range_m / self._step_m))
        self._ranges_m = ((np.arange(n_samples, dtype=np.float32) + 0.5) * self._step_m)
        self._heights = world.surface_heights_m()
        self._flat_surface = np.ascontiguousarray(world.surface).ravel()
        # Floor z-depth of every row (inf for rows at or above the horizon).
        with np.errstate(divide="ignore"):
            floor_z = np.where(self._row_tangents < 0.0, camera.height_m / -self._row_tangents, np.inf)
        self._floor_z = floor_z.astype(np.float32)
        # Rows are ordered top to bottom, so the rows at or above the horizon come first.
        self._n_rows_up = int(np.count_nonzero(self._row_tangents >= 0.0))
        self._inv_tangents_down = (1.0 / self._row_tangents[self._n_rows_up:]).astype(np.float32)
        self._palette = self._build_palette()
        self._nothing_index = len(self._palette) - 1

    def _build_palette(self) -> np.ndarray:
        """Colour of every surface value + 1 (wall, floor, instances...), then the 'nothing' colour last."""
        palette = np.zeros((len(self._heights) + 1, 3), dtype=np.float32)
        palette[WALL_ID + 1] = WALL_RGB
        palette[FLOOR_ID + 1] = FLOOR_RGB
        for obj in self.world.instances.values():
            palette[obj.id + 1] = category_rgb(obj.category)
        palette[-1] = NOTHING_RGB
        return palette

    def _cast_rays(self, pose: Pose2D) -> np.ndarray:
        """Surface value at every (column, sample) along the column rays; off the grid counts as wall."""
        grid = self.world.grid
        bearings = pose.yaw_rad + self._column_angles
        dx = np.cos(bearings).astype(np.float32)[:, None]
        dy = np.sin(bearings).astype(np.float32)[:, None]
        col_f = (np.float32((pose.x_m - grid.origin_x_m) / grid.cell_m)
                 + dx * (self._ranges_m[None, :] / np.float32(grid.cell_m)))
        row_f = (np.float32((pose.y_m - grid.origin_y_m) / grid.cell_m)
                 + dy * (self._ranges_m[None, :] / np.float32(grid.cell_m)))
        col = np.floor(col_f).astype(np.int32)
        row = np.floor(row_f).astype(np.int32)
        inside = (col >= 0) & (col < grid.cols) & (row >= 0) & (row < grid.rows)
        flat = np.where(inside, row * grid.cols + col, 0)
        return np.where(inside, self._flat_surface[flat], WALL_ID)

    def _segments(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """First few runs of equal non-floor values per ray: value, entry and exit z-depth, and validity."""
        width = samples.shape[0]
        solid = samples != FLOOR_ID
        differs = samples[:, 1:] != samples[:, :-1]
        starts = solid.copy()
        starts[:, 1:] &= differs
        ends = solid.copy()
        ends[:, :-1] &= differs
        start_col, start_k = np.nonzero(starts)
        _, end_k = np.nonzero(ends)  # every run has one start and one end, in the same order
        # nonzero is row-major, so each column's runs come in order; rank them within their column.
        first_of_column = np.searchsorted(start_col, np.arange(width))
        rank = np.arange(start_col.size) - first_of_column[start_col]
        keep = rank < self._max_segments
        k_max = self._max_segments
        value = np.full((width, k_max), FLOOR_ID, dtype=np.int32)
        entry = np.full((width, k_max), np.inf, dtype=np.float32)
        exit_ = np.full((width, k_max), np.inf, dtype=np.float32)
        valid = np.zeros((width, k_max), dtype=bool)
        c, r = start_col[keep], rank[keep]
        value[c, r] = samples[c, start_k[keep]]
        half = np.float32(self._step_m / 2.0)
        entry[c, r] = np.maximum(self._ranges_m[start_k[keep]] - half, 0.0)
        exit_[c, r] = self._ranges_m[end_k[keep]] + half
        valid[c, r] = True
        entry *= self._cos_column[:, None]
        exit_ *= self._cos_column[:, None]
        return value, entry, exit_, valid

    def _truncate_after_blocking(self, value: np.ndarray, entry_z: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Drop segments behind one whose front face already fills the column up to the top image row."""
        top_tangent = float(self._row_tangents[0])
        heights = self._heights[value + 1]
        blocks = valid & (self.camera.height_m + entry_z * top_tangent <= heights)
        blocked_before = (np.cumsum(blocks, axis=1) - blocks) > 0
        return valid & ~blocked_before

    def render(self, pose: Pose2D) -> RenderedFrame:
        """Render the frame seen from `pose` (see module docstring for the model)."""
        cam = self.camera
        value, entry_z, exit_z, valid = self._segments(self._cast_rays(pose))
        valid = self._truncate_after_blocking(value, entry_z, valid)
        # Unused slots get a far finite entry so the arithmetic below stays free of inf * 0.
        entry_z = np.where(valid, entry_z, _FAR_Z_M)
        exit_z = np.where(valid, exit_z, _FAR_Z_M)
        seg_rise = self._heights[value + 1] - np.float32(cam.height_m)  # segment top relative to the camera

        n_up = self._n_rows_up
        t_up = self._row_tangents[:n_up, None]
        inv_t_down = self._inv_tangents_down[:, None]
        best_z = np.broadcast_to(self._floor_z[:, None], (cam.height_px, cam.width_px)).copy()
        best_value = np.full(best_z.shape, FLOOR_ID, dtype=np.int32)
        top_face = np.zeros(best_z.shape, dtype=bool)
        up_z, down_z = best_z[:n_up], best_z[n_up:]
        up_value, down_value = best_value[:n_up], best_value[n_up:]
        down_top = top_face[n_up:]
        for m in range(self._max_segments):
            if not valid[:, m].any():
                break
            e = entry_z[None, :, m]
            rise = seg_rise[None, :, m]
            seg_value = value[None, :, m]
            # Level or rising rows: only the front face can be hit, while the ray is still below the top.
            hit_up = np.where(e * t_up <= rise, e, np.inf)
            closer = hit_up < up_z
            np.copyto(up_z, hit_up, where=closer)
            np.copyto(up_value, np.broadcast_to(seg_value, closer.shape), where=closer)
            # Falling rows: the front face if the ray is below the top at entry, else the top face where
            # the ray descends through it; either way only before the segment's exit.
            hit_down = np.maximum(e, rise * inv_t_down)
            hit_down = np.where(hit_down <= exit_z[None, :, m], hit_down, np.inf)
            closer = hit_down < down_z
            np.copyto(down_z, hit_down, where=closer)
            np.copyto(down_value, np.broadcast_to(seg_value, closer.shape), where=closer)
            np.copyto(down_top, hit_down > e, where=closer)

        seen = best_z <= cam.max_depth_m
        depth = np.where(seen & (best_z >= cam.min_depth_m), best_z, 0.0).astype(np.float32)
        semantic = np.where(seen & (best_value > FLOOR_ID), best_value, 0).astype(np.int32)
        palette_index = np.where(seen, best_value + 1, self._nothing_index)
        brightness = 1.0 - (1.0 - FAR_BRIGHTNESS) / cam.max_depth_m * np.minimum(best_z, cam.max_depth_m)
        front_face = ~top_face & (best_value != FLOOR_ID)
        brightness = np.where(front_face, brightness * FRONT_FACE_BRIGHTNESS, brightness)
        brightness = np.where(seen, brightness, 1.0).astype(np.float32)
        rgb = (self._palette[palette_index] * brightness[:, :, None]).astype(np.uint8)
        return RenderedFrame(rgb=rgb, depth=depth, semantic=semantic)
