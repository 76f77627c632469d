"""The ground-truth detector: one detection per visible labelled instance of the simulator's semantic
channel, as the paper's simulation does ("we use ground-truth semantic information for all simulated
baselines", paper section 5).
"""

from __future__ import annotations

import numpy as np

from services.perception.detection import (
    DetectedObject,
    DetectorConfigError,
    FrameError,
    FrameView,
    detection_sort_key,
    locate_on_columns,
    valid_depth,
)


def _grouped_medians(
    groups: np.ndarray, values: np.ndarray, n_groups: int, span: float
) -> tuple[np.ndarray, np.ndarray]:
    """Median of ``values`` (all in [0, span)) per group id in [0, n_groups), with one sort.

    Returns (medians, counts); groups without values get NaN. Sorting ``group * span + value``
    orders by group then value, so each group's median sits at known offsets.
    """
    counts = np.bincount(groups, minlength=n_groups)
    medians = np.full(n_groups, np.nan)
    if groups.size == 0:
        return medians, counts
    keys = np.sort(groups.astype(np.float64) * span + values)
    starts = np.cumsum(counts) - counts
    has = counts > 0
    lower = keys[(starts + (counts - 1) // 2)[has]]
    upper = keys[(starts + counts // 2)[has]]
    offsets = np.flatnonzero(has).astype(np.float64) * span
    medians[has] = 0.5 * (lower + upper) - offsets
    return medians, counts


def _instance_slots(semantic: np.ndarray, known_ids: np.ndarray) -> np.ndarray:
    """Index into ``known_ids`` (sorted) of every pixel's instance id, -1 where it is not listed."""
    if known_ids[0] >= 1 and known_ids[-1] <= max(semantic.size, 4096):
        # Lookup table no larger than the image: ids outside [0, max] clip to entry 0 or the last
        # entry, both "not listed".
        table = np.full(int(known_ids[-1]) + 2, -1, dtype=np.int64)
        table[known_ids] = np.arange(known_ids.size)
        return np.take(table, semantic, mode="clip")
    ids = semantic.astype(np.int64, copy=False)
    index = np.minimum(np.searchsorted(known_ids, ids), known_ids.size - 1)
    return np.where(known_ids[index] == ids, index, -1)


def _histogram_medians(hist: np.ndarray) -> np.ndarray:
    """Median bin index per row of a histogram (mean of the two middle samples when even, like np.median)."""
    cumulative = np.cumsum(hist, axis=1)
    total = cumulative[:, -1]
    lower_rank = (total - 1) // 2
    upper_rank = total // 2
    lower = np.argmax(cumulative > lower_rank[:, None], axis=1)
    upper = np.argmax(cumulative > upper_rank[:, None], axis=1)
    return 0.5 * (lower + upper)


def _histogram_bounds(hist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last non-empty bin per row of a histogram."""
    present = hist > 0
    first = np.argmax(present, axis=1)
    last = hist.shape[1] - 1 - np.argmax(present[:, ::-1], axis=1)
    return first, last


class SemanticDetector:
    """Ground-truth detector: one detection per visible labelled instance of the semantic channel.

    This is the paper's simulated perception (section 5: ground-truth semantics for all simulated
    methods). The box and pixel count are those of the instance's pixels (what
    ``cv2.boundingRect``/``cv2.countNonZero`` give on its mask, computed for all instances at once
    from per-instance row/column histograms); the position is the median valid depth of its
    pixels, seen at their median column, back-projected with the camera model.
    """

    needs_segmentation = True

    def __init__(self, min_mask_px: int = 20, max_detections: int = 64) -> None:
        if min_mask_px < 1:
            raise DetectorConfigError(f"min_mask_px must be >= 1, got {min_mask_px}")
        if max_detections < 1:
            raise DetectorConfigError(f"max_detections must be >= 1, got {max_detections}")
        self.min_mask_px = int(min_mask_px)
        self.max_detections = int(max_detections)

    def detect(self, frame: FrameView) -> list[DetectedObject]:
        camera = frame.camera
        if frame.semantic is None:
            raise FrameError("the semantic detector needs the frame's segmentation")
        height, width = frame.semantic.shape
        known_ids = np.array(sorted(i for i in frame.instance_labels if i != 0), dtype=np.int64)
        if known_ids.size == 0:
            return []
        slot = _instance_slots(frame.semantic, known_ids)  # -1 where no labelled instance
        counts = np.bincount((slot + 1).reshape(-1), minlength=known_ids.size + 1)[1:]
        kept = np.flatnonzero(counts >= self.min_mask_px)
        if kept.size == 0:
            return []
        n = kept.size
        # Renumber the kept instances 1..n (0 = anything else) so the work below does not grow with
        # the number of labelled instances the frame message lists.
        renumber = np.zeros(known_ids.size + 1, dtype=np.int64)
        renumber[kept + 1] = np.arange(1, n + 1)
        group = np.take(renumber, slot + 1)

        # Per-instance column and row histograms in two bincounts: they give the boxes and median
        # columns of every instance at once.
        col_hist = np.bincount(
            (group * width + np.arange(width)).reshape(-1), minlength=(n + 1) * width
        ).reshape(n + 1, width)[1:]
        row_hist = np.bincount(
            (group * height + np.arange(height)[:, None]).reshape(-1), minlength=(n + 1) * height
        ).reshape(n + 1, height)[1:]
        x0, x1 = _histogram_bounds(col_hist)
        y0, y1 = _histogram_bounds(row_hist)
        median_col = _histogram_medians(col_hist)

        depth = frame.depth
        readings = np.flatnonzero((valid_depth(depth, camera) & (group > 0)).reshape(-1))
        median_depth, _ = _grouped_medians(
            group.reshape(-1)[readings] - 1,
            depth.reshape(-1)[readings].astype(np.float64),
            n,
            camera.max_depth_m + 1.0,
        )
        counts = counts[kept]
        kept_ids = known_ids[kept]

        seen = np.flatnonzero(np.isfinite(median_depth))  # instances with no valid depth are skipped
        if seen.size > self.max_detections:
            # Keep the largest instances: they are the most reliable and the likeliest to matter.
            order = np.lexsort((kept_ids[seen], -counts[seen]))
            seen = np.sort(seen[order[: self.max_detections]])
        x_m, y_m = locate_on_columns(camera, frame.pose, median_col[seen], median_depth[seen])

        detections = [
            DetectedObject(
                label=frame.instance_labels[int(kept_ids[k])],
                box_xyxy=(int(x0[k]), int(y0[k]), int(x1[k]), int(y1[k])),
                mask_px=int(counts[k]),
                x_m=float(x_m[i]),
                y_m=float(y_m[i]),
                depth_m=float(median_depth[k]),
                confidence=1.0,
            )
            for i, k in enumerate(seen)
        ]
        detections.sort(key=detection_sort_key)
        return detections
