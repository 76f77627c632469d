"""Time synchronisation of a robot's camera and odometry by their stamps (ROS time, not ours).

A frame is a colour image and a depth image whose stamps lie within `slop_s` of each other, with the
base's pose at that moment from odometry (interpolated between the two samples around it, or the
nearest within `slop_s`). Pure: no clock of its own.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from shared.geometry import Pose2D

T = TypeVar("T")


@dataclass(frozen=True)
class SyncedFrame:
    stamp_s: float
    rgb: np.ndarray
    depth: np.ndarray
    pose: Pose2D


class _Stamped(Generic[T]):
    """The last few items of one input, in stamp order."""

    def __init__(self, keep: int) -> None:
        self.items: deque[tuple[float, T]] = deque(maxlen=keep)

    def add(self, stamp_s: float, item: T) -> None:
        if self.items and stamp_s < self.items[-1][0]:  # out of order (a replayed bag): keep the order
            self.items = deque(sorted([*self.items, (stamp_s, item)], key=lambda p: p[0]), maxlen=self.items.maxlen)
        else:
            self.items.append((stamp_s, item))

    def nearest(self, stamp_s: float, slop_s: float) -> tuple[float, T] | None:
        best = min(self.items, key=lambda p: abs(p[0] - stamp_s), default=None)
        return best if best is not None and abs(best[0] - stamp_s) <= slop_s else None

    def drop_until(self, stamp_s: float) -> None:
        while self.items and self.items[0][0] <= stamp_s:
            self.items.popleft()


class StampSync:
    def __init__(self, slop_s: float = 0.05, odom_keep: int = 400) -> None:
        self.slop_s = slop_s
        self.rgb: _Stamped[np.ndarray] = _Stamped(8)
        self.depth: _Stamped[np.ndarray] = _Stamped(8)
        self.odom: _Stamped[Pose2D] = _Stamped(odom_keep)
        self.last_frame_stamp_s = -math.inf

    def pose_at(self, stamp_s: float) -> Pose2D | None:
        """The base's pose at a stamp: interpolated between the odometry samples around it, else the
        nearest one within the slop; None when odometry does not cover it."""
        items = self.odom.items
        stamps = [s for s, _ in items]
        i = bisect.bisect_left(stamps, stamp_s)
        if 0 < i < len(items) and stamps[i] - stamps[i - 1] <= 4 * self.slop_s:
            (s0, p0), (s1, p1) = items[i - 1], items[i]
            f = (stamp_s - s0) / (s1 - s0) if s1 > s0 else 0.0
            turn = math.atan2(math.sin(p1.yaw_rad - p0.yaw_rad), math.cos(p1.yaw_rad - p0.yaw_rad))
            return Pose2D(p0.x_m + f * (p1.x_m - p0.x_m), p0.y_m + f * (p1.y_m - p0.y_m), p0.yaw_rad + f * turn)
        near = self.odom.nearest(stamp_s, self.slop_s)
        return near[1] if near else None

    def pop_frame(self, not_before_s: float = -math.inf) -> SyncedFrame | None:
        """The newest colour/depth pair taken at or after `not_before_s` that odometry covers; older
        images are dropped with it."""
        for rgb_stamp, rgb in reversed(self.rgb.items):
            if rgb_stamp < not_before_s or rgb_stamp <= self.last_frame_stamp_s:
                break
            depth = self.depth.nearest(rgb_stamp, self.slop_s)
            pose = self.pose_at(rgb_stamp)
            if depth is None or pose is None:
                continue
            self.rgb.drop_until(rgb_stamp)
            self.depth.drop_until(depth[0])
            self.last_frame_stamp_s = rgb_stamp
            return SyncedFrame(rgb_stamp, rgb, depth[1], pose)
        return None

    def latest_odom(self) -> tuple[float, Pose2D] | None:
        return self.odom.items[-1] if self.odom.items else None
