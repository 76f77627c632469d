"""What every detector shares: the frame it sees, the located detection it returns, its errors, and
locating pixels in the world.

Every detection is located in the world from depth through ``CameraModel.backproject`` so that
perception and mapping share one camera geometry (``shared/geometry.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from shared.geometry import CameraModel, Pose2D


class FrameError(ValueError):
    """A frame whose arrays do not fit each other or the camera."""


class DetectorConfigError(ValueError):
    """Detector settings out of range or unknown."""


class DetectorLoadError(RuntimeError):
    """A detector model file that is missing or cannot be loaded."""


class DetectorOutputError(ValueError):
    """A detector model whose output does not follow the documented contract."""


@dataclass(frozen=True)
class FrameView:
    """What a detector sees of one sensor frame (the service shell builds it from the wire messages).

    ``depth`` is z-depth in metres (0 = no reading). ``semantic`` and ``instance_labels`` come from
    the frame's segmentation, when there is one: per-pixel instance ids (0 = none) and the category
    of each id.
    """

    rgb: np.ndarray
    depth: np.ndarray
    pose: Pose2D
    camera: CameraModel
    frame_id: int
    semantic: np.ndarray | None = None
    instance_labels: Mapping[int, str] | None = None

    def __post_init__(self) -> None:
        expected = (self.camera.height_px, self.camera.width_px)
        if self.depth.ndim != 2 or self.depth.shape != expected:
            raise FrameError(f"depth has shape {self.depth.shape}, camera expects {expected}")
        if self.rgb.shape != (*expected, 3):
            raise FrameError(f"rgb has shape {self.rgb.shape}, camera expects {(*expected, 3)}")
        if self.rgb.dtype != np.uint8:
            raise FrameError(f"rgb must be uint8, got {self.rgb.dtype}")
        if not np.issubdtype(self.depth.dtype, np.floating):
            raise FrameError(f"depth must be floating point metres, got {self.depth.dtype}")
        if (self.semantic is None) != (self.instance_labels is None):
            raise FrameError("a segmentation needs both its instance ids and their labels")
        if self.semantic is not None:
            self._check_segmentation(expected)
        frame_id = self.frame_id
        if isinstance(frame_id, bool) or not isinstance(frame_id, (int, np.integer)) or frame_id < 0:
            # The noise generator is seeded with (seed, frame_id): it needs a non-negative integer.
            raise FrameError(f"frame_id must be a non-negative integer, got {frame_id!r}")

    def _check_segmentation(self, expected: tuple[int, int]) -> None:
        if self.semantic.shape != expected:
            raise FrameError(f"semantic has shape {self.semantic.shape}, camera expects {expected}")
        if not np.issubdtype(self.semantic.dtype, np.integer):
            raise FrameError(f"semantic must hold integer instance ids, got {self.semantic.dtype}")
        if any(isinstance(key, bool) or not isinstance(key, (int, np.integer)) for key in self.instance_labels):
            raise FrameError("instance_labels keys must be integer instance ids")


@dataclass(frozen=True)
class DetectedObject:
    """One object seen in one frame, located on the floor plane.

    ``box_xyxy`` is inclusive pixel bounds (x0, y0, x1, y1); ``x_m, y_m`` is the world position of
    the object's visible surface and ``depth_m`` the median z-depth of its pixels.
    """

    label: str
    box_xyxy: tuple[int, int, int, int]
    mask_px: int
    x_m: float
    y_m: float
    depth_m: float
    confidence: float


class Detector(Protocol):
    """Anything that turns a frame into located detections. One that reads a segmentation (not the
    image) says so, and gets only frames that have one."""

    needs_segmentation: bool

    def detect(self, frame: FrameView) -> list[DetectedObject]: ...


def detection_sort_key(det: DetectedObject) -> tuple:
    """The order detectors return detections in, so equal frames give equal lists."""
    return (det.label, det.box_xyxy, -det.mask_px, det.x_m, det.y_m)


def valid_depth(depth_m: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Readings inside the sensor's range: the same rule ``CameraModel.backproject`` applies."""
    return (depth_m >= camera.min_depth_m) & (depth_m <= camera.max_depth_m)


def locate_on_columns(
    camera: CameraModel, pose: Pose2D, column_px: np.ndarray, depth_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) of points at z-depth ``depth_m`` seen at (fractional) pixel ``column_px``.

    Reuses ``CameraModel.backproject`` on a strip image with one row per point (x, y do not depend
    on the pixel row). A point's world position is linear in the column at fixed depth, so
    interpolating between the two neighbouring integer columns is exact for half-pixel medians.
    """
    n = int(column_px.size)
    if n == 0:
        return np.empty(0), np.empty(0)
    width = camera.width_px
    column = np.clip(np.asarray(column_px, dtype=np.float64), 0.0, width - 1.0)
    lo = np.floor(column).astype(np.int64)
    hi = np.minimum(lo + 1, width - 1)
    frac = column - lo
    rows = np.arange(n)
    strip = np.zeros((n, width), dtype=np.float64)
    strip[rows, lo] = depth_m
    strip[rows, hi] = depth_m
    x, y, _ = dataclasses.replace(camera, height_px=n).backproject(strip, pose)
    x_m = x[rows, lo] * (1.0 - frac) + x[rows, hi] * frac
    y_m = y[rows, lo] * (1.0 - frac) + y[rows, hi] * frac
    return x_m, y_m


def locate_boxes(frame: FrameView, boxes: np.ndarray, label_ids: np.ndarray, scores: np.ndarray,
                 labels: Sequence[str], score_threshold: float) -> list[DetectedObject]:
    """Detections of an image detector's boxes: those with ``score >= score_threshold``, a label id
    indexing ``labels`` and a finite, non-empty box, each located at the median valid depth inside its
    box, seen at the box's centre column. Boxes are (x0, y0, x1, y1) in continuous pixel coordinates
    (pixel i spans [i, i + 1)); ``mask_px`` is the box's area and ``confidence`` its score. Boxes with
    no valid depth are skipped."""
    camera = frame.camera
    height, width = frame.depth.shape
    keep = ((scores >= score_threshold) & (label_ids >= 0) & (label_ids < len(labels))
            & np.isfinite(boxes).all(axis=1))
    # Continuous [x0, x1) bounds to inclusive pixel indices, clipped to the image.
    x0 = np.clip(np.floor(boxes[:, 0]), 0, width - 1).astype(np.int64)
    y0 = np.clip(np.floor(boxes[:, 1]), 0, height - 1).astype(np.int64)
    x1 = np.clip(np.ceil(boxes[:, 2]) - 1, 0, width - 1).astype(np.int64)
    y1 = np.clip(np.ceil(boxes[:, 3]) - 1, 0, height - 1).astype(np.int64)
    keep &= (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]) & (x1 >= x0) & (y1 >= y0)
    depth = frame.depth
    valid = valid_depth(depth, camera)
    found: list[tuple[int, float]] = []
    for i in np.flatnonzero(keep):
        window = depth[y0[i] : y1[i] + 1, x0[i] : x1[i] + 1]
        readings = window[valid[y0[i] : y1[i] + 1, x0[i] : x1[i] + 1]]
        if readings.size:
            found.append((int(i), float(np.median(readings))))
    if not found:
        return []
    index = np.array([i for i, _ in found], dtype=np.int64)
    median_depth = np.array([d for _, d in found])
    x_m, y_m = locate_on_columns(camera, frame.pose, 0.5 * (x0[index] + x1[index]), median_depth)
    detections = [
        DetectedObject(label=labels[int(label_ids[i])], box_xyxy=(int(x0[i]), int(y0[i]), int(x1[i]), int(y1[i])),
                       mask_px=int((x1[i] - x0[i] + 1) * (y1[i] - y0[i] + 1)), x_m=float(x_m[j]), y_m=float(y_m[j]),
                       depth_m=float(median_depth[j]), confidence=float(scores[i]))
        for j, i in enumerate(index)
    ]
    detections.sort(key=detection_sort_key)
    return detections
