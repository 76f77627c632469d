"""Object detectors of the perception service: frame in, located object detections out.

Pure core (no bus, no I/O besides loading a model file). Three detectors share one interface
(DESIGN section 4):

- ``SemanticDetector`` reads the simulator's ground-truth instance channel, as the paper's
  simulation does ("we use ground-truth semantic information for all simulated baselines",
  paper section 5);
- ``NoisyDetector`` wraps any detector with missed detections, false labels and position jitter,
  so the heuristic can be tested under imperfect perception;
- ``TorchScriptDetector`` runs a real model on the RGB image, as a robot would.

Every detection is located in the world from depth through ``CameraModel.backproject`` so that
perception and mapping share one camera geometry (``shared/geometry.py``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Protocol

import numpy as np

from shared.geometry import CameraModel, Pose2D

__all__ = [
    "DetectedObject",
    "Detector",
    "DetectorConfigError",
    "DetectorLoadError",
    "DetectorOutputError",
    "DETECTOR_KINDS",
    "FrameError",
    "FrameView",
    "NoisyDetector",
    "SemanticDetector",
    "TorchScriptDetector",
    "build_detector",
]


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
    """What a detector sees of one sensor frame (the service shell builds it from the wire message).

    ``depth`` is z-depth in metres (0 = no reading); ``semantic`` holds per-pixel instance ids
    (0 = none) and ``instance_labels`` maps an instance id to its category.
    """

    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    instance_labels: Mapping[int, str]
    pose: Pose2D
    camera: CameraModel
    frame_id: int

    def __post_init__(self) -> None:
        expected = (self.camera.height_px, self.camera.width_px)
        if self.depth.ndim != 2 or self.depth.shape != expected:
            raise FrameError(f"depth has shape {self.depth.shape}, camera expects {expected}")
        if self.semantic.shape != expected:
            raise FrameError(f"semantic has shape {self.semantic.shape}, camera expects {expected}")
        if self.rgb.shape != (*expected, 3):
            raise FrameError(f"rgb has shape {self.rgb.shape}, camera expects {(*expected, 3)}")
        if self.rgb.dtype != np.uint8:
            raise FrameError(f"rgb must be uint8, got {self.rgb.dtype}")
        if not np.issubdtype(self.depth.dtype, np.floating):
            raise FrameError(f"depth must be floating point metres, got {self.depth.dtype}")
        if not np.issubdtype(self.semantic.dtype, np.integer):
            raise FrameError(f"semantic must hold integer instance ids, got {self.semantic.dtype}")
        instance_ids = self.instance_labels
        if any(isinstance(key, bool) or not isinstance(key, (int, np.integer)) for key in instance_ids):
            raise FrameError("instance_labels keys must be integer instance ids")
        frame_id = self.frame_id
        if isinstance(frame_id, bool) or not isinstance(frame_id, (int, np.integer)) or frame_id < 0:
            # The noise generator is seeded with (seed, frame_id): it needs a non-negative integer.
            raise FrameError(f"frame_id must be a non-negative integer, got {frame_id!r}")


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
    """Anything that turns a frame into located detections."""

    def detect(self, frame: FrameView) -> list[DetectedObject]: ...


def _detection_sort_key(det: DetectedObject) -> tuple:
    return (det.label, det.box_xyxy, -det.mask_px, det.x_m, det.y_m)


def _valid_depth(depth_m: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Readings inside the sensor's range: the same rule ``CameraModel.backproject`` applies."""
    return (depth_m >= camera.min_depth_m) & (depth_m <= camera.max_depth_m)


def _locate_on_columns(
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

    def __init__(self, min_mask_px: int = 20, max_detections: int = 64) -> None:
        if min_mask_px < 1:
            raise DetectorConfigError(f"min_mask_px must be >= 1, got {min_mask_px}")
        if max_detections < 1:
            raise DetectorConfigError(f"max_detections must be >= 1, got {max_detections}")
        self.min_mask_px = int(min_mask_px)
        self.max_detections = int(max_detections)

    def detect(self, frame: FrameView) -> list[DetectedObject]:
        camera = frame.camera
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
        readings = np.flatnonzero((_valid_depth(depth, camera) & (group > 0)).reshape(-1))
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
        x_m, y_m = _locate_on_columns(camera, frame.pose, median_col[seen], median_depth[seen])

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
        detections.sort(key=_detection_sort_key)
        return detections


def _check_probability(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise DetectorConfigError(f"{name} must be a probability in [0, 1], got {value}")
    return value


class NoisyDetector:
    """Imperfect perception around any detector (DESIGN section 4: missed detections, false labels,
    position jitter), reproducible per frame.

    The noise of a frame is drawn from ``np.random.default_rng((seed, frame_id))`` with a fixed
    number of draws per detection, so the same seed and frame give the same noise whatever the
    timing or the order frames arrive in. A swapped label keeps ``false_label_confidence_scale``
    of its confidence.
    """

    def __init__(
        self,
        inner: Detector,
        miss_prob: float,
        false_label_prob: float,
        jitter_m: float,
        labels: Sequence[str],
        seed: int,
        false_label_confidence_scale: float = 0.5,
    ) -> None:
        self.inner = inner
        self.miss_prob = _check_probability("miss_prob", miss_prob)
        self.false_label_prob = _check_probability("false_label_prob", false_label_prob)
        self.false_label_confidence_scale = _check_probability(
            "false_label_confidence_scale", false_label_confidence_scale
        )
        jitter_m = float(jitter_m)
        if not (math.isfinite(jitter_m) and jitter_m >= 0.0):
            raise DetectorConfigError(f"jitter_m must be a finite distance >= 0 m, got {jitter_m}")
        self.jitter_m = jitter_m
        self.labels: tuple[str, ...] = tuple(dict.fromkeys(labels))  # unique, order kept
        if self.false_label_prob > 0.0 and len(self.labels) < 2:
            raise DetectorConfigError(
                f"false_label_prob > 0 needs at least two labels to swap between, got {list(self.labels)}"
            )
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise DetectorConfigError(f"seed must be a non-negative integer, got {seed!r}")
        self.seed = int(seed)

    def detect(self, frame: FrameView) -> list[DetectedObject]:
        clean = self.inner.detect(frame)
        if not clean:
            return []
        rng = np.random.default_rng((self.seed, int(frame.frame_id)))
        n = len(clean)
        miss_draw = rng.random(n)
        false_draw = rng.random(n)
        label_draw = rng.random(n)
        jitter = rng.normal(0.0, 1.0, size=(n, 2)) * self.jitter_m

        noisy: list[DetectedObject] = []
        for i, det in enumerate(clean):
            if miss_draw[i] < self.miss_prob:
                continue
            label, confidence = det.label, det.confidence
            if false_draw[i] < self.false_label_prob:
                others = [candidate for candidate in self.labels if candidate != det.label]
                if others:
                    label = others[min(int(label_draw[i] * len(others)), len(others) - 1)]
                    confidence = det.confidence * self.false_label_confidence_scale
            noisy.append(
                dataclasses.replace(
                    det,
                    label=label,
                    confidence=confidence,
                    x_m=det.x_m + float(jitter[i, 0]),
                    y_m=det.y_m + float(jitter[i, 1]),
                )
            )
        noisy.sort(key=_detection_sort_key)
        return noisy


class TorchScriptDetector:
    """Detector backed by a TorchScript model, for a real robot (DESIGN section 4).

    Model contract:

    - input: one float32 tensor ``[1, 3, H, W]``, RGB, values in [0, 1], on ``device``;
    - output: a tuple ``(boxes, label_ids, scores)`` with ``boxes`` float ``[N, 4]`` as
      (x0, y0, x1, y1) in continuous pixel coordinates (pixel i spans [i, i + 1), the torchvision
      convention), ``label_ids`` int64 ``[N]`` indexing ``labels`` and ``scores`` float ``[N]``.

    Detections with ``score >= score_threshold``, a valid label id and a finite, non-empty box are
    kept. Each is located at the median valid depth inside its box, seen at the box's centre
    column; ``mask_px`` is the box's area in pixels and ``confidence`` its score. Boxes without any
    valid depth are skipped.
    """

    def __init__(
        self,
        model_path: str | Path,
        labels: Sequence[str],
        score_threshold: float = 0.5,
        device: str = "cpu",
    ) -> None:
        import torch  # imported here: torch takes seconds to import and only this detector needs it

        self.model_path = Path(model_path)
        self.labels: tuple[str, ...] = tuple(labels)
        if not self.labels:
            raise DetectorConfigError("labels must name at least one category")
        self.score_threshold = float(score_threshold)
        if not math.isfinite(self.score_threshold):
            raise DetectorConfigError(f"score_threshold must be finite, got {score_threshold}")
        try:
            self.device = torch.device(device)
        except RuntimeError as exc:
            raise DetectorConfigError(f"unknown torch device {device!r}: {exc}") from exc
        if not self.model_path.is_file():
            raise DetectorLoadError(f"TorchScript model file not found: {self.model_path}")
        try:
            model = torch.jit.load(str(self.model_path), map_location=self.device)
        except Exception as exc:  # torch raises RuntimeError/ValueError/zip errors for bad files
            raise DetectorLoadError(f"cannot load TorchScript model {self.model_path}: {exc}") from exc
        self.model = model.eval()

    def _run_model(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        with torch.inference_mode():
            if not (rgb.flags.c_contiguous and rgb.flags.writeable):
                rgb = np.array(rgb, order="C")  # frames decoded from the wire are read-only views
            image = torch.from_numpy(rgb).to(self.device)
            image = image.permute(2, 0, 1).unsqueeze(0).to(torch.float32).div_(255.0)
            output = self.model(image)
        return self._check_output(output)

    def _check_output(self, output: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        where = f"TorchScript model {self.model_path}"
        if not isinstance(output, (tuple, list)) or len(output) != 3:
            kind = type(output).__name__
            if isinstance(output, (tuple, list)):
                kind += f" of length {len(output)}"
            raise DetectorOutputError(f"{where} must return a tuple (boxes, label_ids, scores), got a {kind}")
        names = ("boxes", "label_ids", "scores")
        for name, tensor in zip(names, output):
            if not isinstance(tensor, torch.Tensor):
                raise DetectorOutputError(f"{where}: {name} must be a tensor, got {type(tensor).__name__}")
        boxes, label_ids, scores = output
        if boxes.dim() != 2 or boxes.shape[1] != 4:
            raise DetectorOutputError(f"{where}: boxes must have shape [N, 4], got {list(boxes.shape)}")
        n = boxes.shape[0]
        if label_ids.dim() != 1 or label_ids.shape[0] != n:
            raise DetectorOutputError(
                f"{where}: label_ids must have shape [{n}] (one per box), got {list(label_ids.shape)}"
            )
        if scores.dim() != 1 or scores.shape[0] != n:
            raise DetectorOutputError(
                f"{where}: scores must have shape [{n}] (one per box), got {list(scores.shape)}"
            )
        if not boxes.is_floating_point():
            raise DetectorOutputError(f"{where}: boxes must be floating point pixels, got {boxes.dtype}")
        if label_ids.is_floating_point() or label_ids.is_complex() or label_ids.dtype == torch.bool:
            raise DetectorOutputError(f"{where}: label_ids must be integers, got {label_ids.dtype}")
        if not scores.is_floating_point():
            raise DetectorOutputError(f"{where}: scores must be floating point, got {scores.dtype}")
        return (
            boxes.detach().cpu().to(torch.float64).numpy(),
            label_ids.detach().cpu().to(torch.int64).numpy(),
            scores.detach().cpu().to(torch.float64).numpy(),
        )

    def detect(self, frame: FrameView) -> list[DetectedObject]:
        boxes, label_ids, scores = self._run_model(frame.rgb)
        camera = frame.camera
        height, width = frame.depth.shape
        keep = (
            (scores >= self.score_threshold)
            & (label_ids >= 0)
            & (label_ids < len(self.labels))
            & np.isfinite(boxes).all(axis=1)
        )
        # Continuous [x0, x1) bounds to inclusive pixel indices, clipped to the image.
        x0 = np.clip(np.floor(boxes[:, 0]), 0, width - 1).astype(np.int64)
        y0 = np.clip(np.floor(boxes[:, 1]), 0, height - 1).astype(np.int64)
        x1 = np.clip(np.ceil(boxes[:, 2]) - 1, 0, width - 1).astype(np.int64)
        y1 = np.clip(np.ceil(boxes[:, 3]) - 1, 0, height - 1).astype(np.int64)
        keep &= (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]) & (x1 >= x0) & (y1 >= y0)

        depth = frame.depth
        valid = _valid_depth(depth, camera)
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
        x_m, y_m = _locate_on_columns(camera, frame.pose, 0.5 * (x0[index] + x1[index]), median_depth)
        detections = [
            DetectedObject(
                label=self.labels[int(label_ids[i])],
                box_xyxy=(int(x0[i]), int(y0[i]), int(x1[i]), int(y1[i])),
                mask_px=int((x1[i] - x0[i] + 1) * (y1[i] - y0[i] + 1)),
                x_m=float(x_m[j]),
                y_m=float(y_m[j]),
                depth_m=float(median_depth[j]),
                confidence=float(scores[i]),
            )
            for j, i in enumerate(index)
        ]
        detections.sort(key=_detection_sort_key)
        return detections


DETECTOR_KINDS: tuple[str, ...] = ("semantic", "torchscript")
_NOISE_OPTIONS = frozenset(
    {"miss_prob", "false_label_prob", "jitter_m", "labels", "seed", "false_label_confidence_scale"}
)
_KIND_OPTIONS: Mapping[str, frozenset[str]] = MappingProxyType({
    "semantic": frozenset({"min_mask_px", "max_detections"}),
    "torchscript": frozenset({"model_path", "labels", "score_threshold", "device"}),
})


def build_detector(kind: str, noise: Mapping[str, Any] | None = None, **options: Any) -> Detector:
    """Build a detector from settings: ``kind`` is "semantic" or "torchscript", ``options`` go to
    its constructor, and a ``noise`` mapping (NoisyDetector's arguments except ``inner``) wraps it.

    Noise ``labels`` default to the TorchScript model's labels; ``seed`` defaults to 0.
    """
    if kind not in _KIND_OPTIONS:
        raise DetectorConfigError(f"unknown detector kind {kind!r}; expected one of {list(DETECTOR_KINDS)}")
    unknown = sorted(set(options) - _KIND_OPTIONS[kind])
    if unknown:
        raise DetectorConfigError(
            f"unknown option(s) {unknown} for detector kind {kind!r}; allowed: {sorted(_KIND_OPTIONS[kind])}"
        )
    detector: Detector
    if kind == "semantic":
        detector = SemanticDetector(**options)
    else:
        if "model_path" not in options or "labels" not in options:
            raise DetectorConfigError("detector kind 'torchscript' needs model_path and labels")
        detector = TorchScriptDetector(**options)
    if noise is None:
        return detector
    unknown = sorted(set(noise) - _NOISE_OPTIONS)
    if unknown:
        raise DetectorConfigError(f"unknown noise option(s) {unknown}; allowed: {sorted(_NOISE_OPTIONS)}")
    noise_options = dict(noise)
    noise_options.setdefault("labels", tuple(options.get("labels", ())))
    noise_options.setdefault("seed", 0)
    for required in ("miss_prob", "false_label_prob", "jitter_m"):
        noise_options.setdefault(required, 0.0)
    return NoisyDetector(detector, **noise_options)
