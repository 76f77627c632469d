"""Planar geometry of house outlines: polygon area, centroid and containment, rotated rectangles,
self-intersections and whether a segment lies on an outline.

Vectorised numpy on (n, 2) vertex arrays; used by the house model and its validation, the generator,
the plot and the raster. Nothing here knows about rooms or doors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Points closer than this are one point (a repeated vertex; segments that touch).
VERTEX_EPS_M = 1e-6
# How far off a room's outline a door segment may lie and still be on its wall.
WALL_TOLERANCE_M = 0.02


def polygon_signed_area(vertices: np.ndarray) -> float:
    """Shoelace area: positive for counter-clockwise vertex order."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def polygon_centroid(vertices: np.ndarray) -> tuple[float, float]:
    x, y = vertices[:, 0], vertices[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = 0.5 * cross.sum()
    if abs(area) < 1e-12:
        return float(x.mean()), float(y.mean())
    return float(((x + xn) * cross).sum() / (6 * area)), float(((y + yn) * cross).sum() / (6 * area))


def points_in_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Even-odd rule for many points at once: (m, 2) points -> (m,) bool."""
    px = points[:, 0][:, None]
    py = points[:, 1][:, None]
    x0, y0 = vertices[:, 0][None, :], vertices[:, 1][None, :]
    x1, y1 = np.roll(vertices[:, 0], -1)[None, :], np.roll(vertices[:, 1], -1)[None, :]
    straddles = (y0 > py) != (y1 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
    crossings = straddles & (px < x_cross)
    return (crossings.sum(axis=1) % 2) == 1


def oriented_rectangle(center: Sequence[float], size: Sequence[float], yaw_rad: float) -> np.ndarray:
    """Corners (4, 2), counter-clockwise, of a rectangle whose size[0] runs along yaw."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    along = np.array([c, s]) * (size[0] / 2.0)
    across = np.array([-s, c]) * (size[1] / 2.0)
    ctr = np.asarray(center, dtype=np.float64)
    return np.stack([ctr - along - across, ctr + along - across, ctr + along + across, ctr - along + across])


def _cross2(ax, ay, bx, by):
    return ax * by - ay * bx


def polygon_self_intersections(vertices: np.ndarray, eps_m: float = VERTEX_EPS_M) -> list[tuple[int, int]]:
    """Pairs (i, j) of non-adjacent edges that touch or cross (edge i joins vertex i to i+1)."""
    n = len(vertices)
    if n < 4:
        return []
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the first and last edges share vertex 0
    i, j = i[keep], j[keep]
    p, p2, q, q2 = a[i], b[i], a[j], b[j]
    r = p2 - p
    s = q2 - q
    d1 = _cross2(r[:, 0], r[:, 1], q[:, 0] - p[:, 0], q[:, 1] - p[:, 1])
    d2 = _cross2(r[:, 0], r[:, 1], q2[:, 0] - p[:, 0], q2[:, 1] - p[:, 1])
    d3 = _cross2(s[:, 0], s[:, 1], p[:, 0] - q[:, 0], p[:, 1] - q[:, 1])
    d4 = _cross2(s[:, 0], s[:, 1], p2[:, 0] - q[:, 0], p2[:, 1] - q[:, 1])
    len_r = np.hypot(r[:, 0], r[:, 1])
    len_s = np.hypot(s[:, 0], s[:, 1])
    tol_r = eps_m * np.maximum(len_r, 1e-12)
    tol_s = eps_m * np.maximum(len_s, 1e-12)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0) & (np.abs(d1) > tol_r) & (np.abs(d2) > tol_r) & (
        np.abs(d3) > tol_s) & (np.abs(d4) > tol_s)

    def on_segment(pt, seg_a, seg_b, d, tol):
        lo = np.minimum(seg_a, seg_b) - eps_m
        hi = np.maximum(seg_a, seg_b) + eps_m
        inside = np.all((pt >= lo) & (pt <= hi), axis=1)
        return (np.abs(d) <= tol) & inside

    touching = (on_segment(q, p, p2, d1, tol_r) | on_segment(q2, p, p2, d2, tol_r)
                | on_segment(p, q, q2, d3, tol_s) | on_segment(p2, q, q2, d4, tol_s))
    hits = np.flatnonzero(proper | touching)
    return [(int(i[k]), int(j[k])) for k in hits]


def segment_on_outline(segment: np.ndarray, vertices: np.ndarray, tolerance_m: float = WALL_TOLERANCE_M) -> bool:
    """Whether the whole segment (2, 2) lies on the polygon's outline, within tolerance.

    Edges parallel to and within tolerance of the segment's line cover intervals of it; the union of
    those intervals must cover the segment. Collinear extra vertices (T-junctions) are thus fine.
    """
    p0, p1 = segment[0], segment[1]
    length = float(np.hypot(*(p1 - p0)))
    if length <= VERTEX_EPS_M:
        return False
    u = (p1 - p0) / length
    nrm = np.array([-u[1], u[0]])
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    off_a = (a - p0) @ nrm
    off_b = (b - p0) @ nrm
    near = (np.abs(off_a) <= tolerance_m) & (np.abs(off_b) <= tolerance_m)
    ta = (a - p0) @ u
    tb = (b - p0) @ u
    lo = np.clip(np.minimum(ta, tb)[near], 0.0, length)
    hi = np.clip(np.maximum(ta, tb)[near], 0.0, length)
    order = np.argsort(lo)
    covered_to = 0.0
    for start, end in zip(lo[order], hi[order]):
        if start > covered_to + tolerance_m:
            return False
        covered_to = max(covered_to, end)
    return covered_to >= length - tolerance_m
