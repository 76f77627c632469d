"""The detector interface and factory (services/perception/detection.py, detectors.py): frames that do not fit
their camera are refused, detections are immutable, and build_detector makes and wraps every kind by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.perception.detectors import (
    DetectedObject,
    DetectorConfigError,
    FrameError,
    FrameView,
    NoisyDetector,
    SemanticDetector,
    build_detector,
)
from tests.unit.detector_frames import CAMERA, POSE_NORTH, H, W, make_frame, red_square_frame, scene_frame
from tests.unit.detector_models import TORCH_JIT_WARNINGS, save_red_finder

pytestmark = TORCH_JIT_WARNINGS


@pytest.fixture(scope="module")
def red_finder_path(tmp_path_factory) -> Path:
    return save_red_finder(tmp_path_factory.mktemp("models"))


def test_factory_builds_a_semantic_detector_with_its_options():
    detector = build_detector("semantic", min_mask_px=5)
    assert isinstance(detector, SemanticDetector) and detector.min_mask_px == 5


def test_factory_wraps_any_detector_in_noise(red_finder_path):
    noisy = build_detector("semantic", noise={"miss_prob": 1.0, "seed": 3})
    assert isinstance(noisy, NoisyDetector) and noisy.detect(scene_frame()) == []
    noisy_model = build_detector(
        "torchscript", model_path=red_finder_path, labels=["chair", "toilet"],
        noise={"false_label_prob": 1.0},
    )
    assert isinstance(noisy_model, NoisyDetector)
    (det,) = noisy_model.detect(red_square_frame())
    assert det.label == "chair"  # the only other label of the model


def test_factory_rejects_unknown_kinds_and_options():
    with pytest.raises(DetectorConfigError, match="unknown detector kind"):
        build_detector("yolo")
    with pytest.raises(DetectorConfigError, match="score_threshold"):
        build_detector("semantic", score_threshold=0.3)
    with pytest.raises(DetectorConfigError, match="jitter"):
        build_detector("semantic", noise={"jiter_m": 0.1})


def test_frame_arrays_that_do_not_fit_the_camera_are_rejected():
    with pytest.raises(FrameError, match="depth"):
        FrameView(np.zeros((H, W, 3), np.uint8), np.zeros((H, W + 1), np.float32), POSE_NORTH, CAMERA, 0)
    with pytest.raises(FrameError, match="semantic"):
        FrameView(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), POSE_NORTH, CAMERA, 0,
                  semantic=np.zeros((H, W - 1), np.int32), instance_labels={})
    with pytest.raises(FrameError, match="both"):
        FrameView(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), POSE_NORTH, CAMERA, 0,
                  semantic=np.zeros((H, W), np.int32))
    with pytest.raises(FrameError, match="frame_id"):
        make_frame([], {}, frame_id=-1)
    with pytest.raises(FrameError, match="instance_labels"):
        make_frame([], {"7": "chair"})


def test_detected_object_is_immutable():
    det = DetectedObject("chair", (0, 0, 1, 1), 4, 0.0, 0.0, 1.0, 1.0)
    with pytest.raises(AttributeError):
        det.label = "sofa"  # type: ignore[misc]
