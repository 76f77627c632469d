"""Furniture footprints for the generator: axis-aligned boxes in metres, a candidate spot for a piece,
and a piece placed in a room."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Box = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax in metres


def boxes_overlap(a: Box, b: Box, margin_m: float = 0.0) -> bool:
    eps = 1e-9
    return (a[0] < b[2] + margin_m - eps and b[0] < a[2] + margin_m - eps
            and a[1] < b[3] + margin_m - eps and b[1] < a[3] + margin_m - eps)


def grow(box: Box, by_m: float) -> Box:
    return (box[0] - by_m, box[1] - by_m, box[2] + by_m, box[3] + by_m)


def union(boxes: list[Box]) -> Box:
    arr = np.array(boxes)
    return (float(arr[:, 0].min()), float(arr[:, 1].min()), float(arr[:, 2].max()), float(arr[:, 3].max()))


@dataclass
class Placed:
    category: str
    center: tuple[float, float]
    width_m: float
    depth_m: float
    height_m: float
    yaw: float
    box: Box
    side: int | None = None  # wall side index if against a wall
    along_m: float = 0.0     # position along that wall


@dataclass
class Candidate:
    center: tuple[float, float]
    width_m: float
    depth_m: float
    yaw: float
    side: int | None
    along_m: float
    height_m: float = 0.0

    def box(self) -> Box:
        along_x = abs(math.cos(self.yaw)) > 0.5
        hx, hy = (self.width_m / 2, self.depth_m / 2) if along_x else (self.depth_m / 2, self.width_m / 2)
        return (self.center[0] - hx, self.center[1] - hy, self.center[0] + hx, self.center[1] + hy)
