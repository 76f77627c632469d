"""Object detectors of the perception service: frame in, located object detections out.

Pure core (no bus, no I/O besides loading a model file). Four detectors share one interface
(docs/simulator.md, "Rendering"):

- ``SemanticDetector`` reads the simulator's ground-truth instance channel, as the paper's
  simulation does ("we use ground-truth semantic information for all simulated baselines",
  paper section 5);
- ``NoisyDetector`` wraps any detector with missed detections, false labels and position jitter,
  so the heuristic can be tested under imperfect perception;
- ``SsdMobileNetDetector`` runs SSD-MobileNet-v2 COCO on the RGB image (OpenCV DNN, weights from a
  pinned package), for a real camera;
- ``TorchScriptDetector`` runs a model of the user's on the RGB image, as a robot would.

Each lives in its own module (``semantic.py``, ``noisy.py``, ``torchscript.py``) on the interface of
``detection.py``; this module is the table of detector kinds and the factory the service calls.

Every detection is located in the world from depth through ``CameraModel.backproject`` so that
perception and mapping share one camera geometry (``shared/geometry.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from services.perception.detection import (
    DetectedObject,
    Detector,
    DetectorConfigError,
    DetectorLoadError,
    DetectorOutputError,
    FrameError,
    FrameView,
)
from services.perception.noisy import NoisyDetector
from services.perception.semantic import SemanticDetector
from services.perception.ssd import SsdMobileNetDetector
from services.perception.torchscript import TorchScriptDetector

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
    "SsdMobileNetDetector",
    "TorchScriptDetector",
    "build_detector",
]


@dataclass(frozen=True)
class _DetectorKind:
    """One row of the table: the constructor, the options it takes and those it cannot do without."""

    build: Callable[..., Detector]
    options: frozenset[str]
    required: tuple[str, ...] = ()


_KINDS: Mapping[str, _DetectorKind] = MappingProxyType({
    "semantic": _DetectorKind(SemanticDetector, frozenset({"min_mask_px", "max_detections"})),
    "ssd": _DetectorKind(SsdMobileNetDetector,
                         frozenset({"model_path", "config_path", "score_threshold", "threads"})),
    "torchscript": _DetectorKind(TorchScriptDetector, frozenset({"model_path", "labels", "score_threshold", "device"}),
                                 required=("model_path", "labels")),
})
DETECTOR_KINDS: tuple[str, ...] = tuple(_KINDS)
_NOISE_OPTIONS = frozenset(
    {"miss_prob", "false_label_prob", "jitter_m", "labels", "seed", "false_label_confidence_scale"}
)


def build_detector(kind: str, noise: Mapping[str, Any] | None = None, **options: Any) -> Detector:
    """Build a detector from settings: ``kind`` is a row of the table, ``options`` go to
    its constructor, and a ``noise`` mapping (NoisyDetector's arguments except ``inner``) wraps it.

    Noise ``labels`` default to the TorchScript model's labels; ``seed`` defaults to 0.
    """
    if kind not in _KINDS:
        raise DetectorConfigError(f"unknown detector kind {kind!r}; expected one of {list(DETECTOR_KINDS)}")
    row = _KINDS[kind]
    unknown = sorted(set(options) - row.options)
    if unknown:
        raise DetectorConfigError(
            f"unknown option(s) {unknown} for detector kind {kind!r}; allowed: {sorted(row.options)}"
        )
    if any(name not in options for name in row.required):
        raise DetectorConfigError(f"detector kind {kind!r} needs {' and '.join(row.required)}")
    detector = row.build(**options)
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
