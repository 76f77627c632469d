"""Imperfect perception around any detector: missed detections, false labels and position jitter, so the
heuristic can be tested under imperfect perception.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from services.perception.detection import DetectedObject, Detector, DetectorConfigError, FrameView, detection_sort_key


def _check_probability(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise DetectorConfigError(f"{name} must be a probability in [0, 1], got {value}")
    return value


class NoisyDetector:
    """Imperfect perception around any detector (missed detections, false labels,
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

    @property
    def needs_segmentation(self) -> bool:
        return self.inner.needs_segmentation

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
        noisy.sort(key=detection_sort_key)
        return noisy
