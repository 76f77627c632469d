"""Frames the detector tests share: instances painted into the semantic and depth channels of the default
160 x 120 camera, and the independent geometry the detections' positions are checked against."""

from __future__ import annotations

import math

import numpy as np

from services.perception.detection import FrameView
from shared.geometry import CameraModel, Pose2D

CAMERA = CameraModel()  # 160 x 120, HFOV 79 deg
H, W = CAMERA.height_px, CAMERA.width_px
POSE_NORTH = Pose2D(1.0, 2.0, math.pi / 2)


def make_frame(
    instances: list[tuple[int, tuple[slice, slice], float]],
    labels: dict[int, str],
    pose: Pose2D = POSE_NORTH,
    frame_id: int = 0,
    rgb: np.ndarray | None = None,
) -> FrameView:
    """Frame with each (id, (rows, cols), depth_m) painted into the semantic and depth channels."""
    semantic = np.zeros((H, W), dtype=np.int32)
    depth = np.zeros((H, W), dtype=np.float32)
    for instance_id, (rows, cols), depth_m in instances:
        semantic[rows, cols] = instance_id
        depth[rows, cols] = depth_m
    if rgb is None:
        rgb = np.zeros((H, W, 3), dtype=np.uint8)
    return FrameView(rgb, depth, pose, CAMERA, frame_id, semantic=semantic, instance_labels=labels)


def expected_surface_point(pose: Pose2D, column_px: float, depth_m: float) -> tuple[float, float]:
    """Independent geometry: a point at z-depth d on bearing b lies at range d / cos(b)."""
    bearing = math.atan((CAMERA.cx - column_px) / CAMERA.focal_px)
    range_m = depth_m / math.cos(bearing)
    return (
        pose.x_m + range_m * math.cos(pose.yaw_rad + bearing),
        pose.y_m + range_m * math.sin(pose.yaw_rad + bearing),
    )


def scene_frame(frame_id: int = 0) -> FrameView:
    return make_frame(
        [
            (1, (slice(20, 60), slice(0, 30)), 1.5),
            (2, (slice(50, 90), slice(60, 90)), 2.0),
            (3, (slice(30, 70), slice(120, 150)), 3.0),
        ],
        {1: "chair", 2: "sofa", 3: "bed"},
        frame_id=frame_id,
    )


def red_square_frame() -> FrameView:
    rgb = np.full((H, W, 3), 90, dtype=np.uint8)
    rgb[50:70, 100:120] = (255, 0, 0)
    frame = make_frame([], {}, rgb=rgb)
    frame.depth[:, :] = 4.0  # far wall
    frame.depth[50:70, 100:120] = 2.5  # the square
    frame.depth[50:52, 100:120] = 0.0  # a few holes
    return frame
