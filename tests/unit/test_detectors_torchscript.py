"""The TorchScript detector (services/perception/torchscript.py): a real model's boxes located from depth, and
clear errors for models that break the output contract or cannot be loaded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.perception.detection import DetectorLoadError, DetectorOutputError, FrameView
from services.perception.torchscript import TorchScriptDetector
from tests.unit.detector_frames import CAMERA, POSE_NORTH, H, W, expected_surface_point, make_frame, red_square_frame
from tests.unit.detector_models import RED, TORCH_JIT_WARNINGS, ColourFinder, save_model, save_red_finder, torch

pytestmark = TORCH_JIT_WARNINGS


class WrongShapes(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.zeros((2, 3)), torch.zeros((2,), dtype=torch.int64), torch.zeros((2,))


class BoxesOnly(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.zeros((1, 4))


class FloatLabelIds(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.zeros((1, 4)), torch.zeros((1,)), torch.ones((1,))


@pytest.fixture(scope="module")
def red_finder_path(tmp_path_factory) -> Path:
    return save_red_finder(tmp_path_factory.mktemp("models"))


def test_torchscript_model_finds_the_coloured_square_at_its_box_and_position(red_finder_path):
    detector = TorchScriptDetector(red_finder_path, labels=["chair", "toilet"], score_threshold=0.5)
    (det,) = detector.detect(red_square_frame())
    assert det.label == "toilet"
    assert det.box_xyxy == (100, 50, 119, 69)
    assert det.mask_px == 400
    assert det.depth_m == pytest.approx(2.5)
    assert det.confidence == pytest.approx(0.9)
    x_m, y_m = expected_surface_point(POSE_NORTH, 109.5, 2.5)
    assert (det.x_m, det.y_m) == pytest.approx((x_m, y_m), abs=1e-6)
    assert det.x_m > POSE_NORTH.x_m  # right of a north-facing agent is east


def test_torchscript_detector_accepts_read_only_frames_from_the_wire(red_finder_path):
    frame = red_square_frame()
    rgb = np.frombuffer(frame.rgb.tobytes(), dtype=np.uint8).reshape(H, W, 3)
    assert not rgb.flags.writeable
    read_only = FrameView(rgb, frame.depth, frame.pose, CAMERA, 0)  # a camera frame: no segmentation
    (det,) = TorchScriptDetector(red_finder_path, labels=["chair", "toilet"]).detect(read_only)
    assert det.box_xyxy == (100, 50, 119, 69)


def test_torchscript_detector_with_nothing_of_the_colour_reports_nothing(red_finder_path):
    detector = TorchScriptDetector(red_finder_path, labels=["chair", "toilet"])
    assert detector.detect(make_frame([], {}, rgb=np.zeros((H, W, 3), np.uint8))) == []


def test_torchscript_detections_below_threshold_or_with_unknown_label_are_dropped(tmp_path):
    weak = save_model(ColourFinder(RED, label_id=0, score=0.3), tmp_path / "weak.pt")
    assert TorchScriptDetector(weak, labels=["chair"], score_threshold=0.5).detect(red_square_frame()) == []
    lenient = TorchScriptDetector(weak, labels=["chair"], score_threshold=0.3)
    assert len(lenient.detect(red_square_frame())) == 1
    unknown = save_model(ColourFinder(RED, label_id=7, score=0.9), tmp_path / "unknown.pt")
    assert TorchScriptDetector(unknown, labels=["chair"]).detect(red_square_frame()) == []


def test_torchscript_model_with_wrong_output_shapes_gives_a_clear_error(tmp_path):
    path = save_model(WrongShapes(), tmp_path / "wrong.pt")
    detector = TorchScriptDetector(path, labels=["chair"])
    with pytest.raises(DetectorOutputError, match=r"boxes must have shape \[N, 4\], got \[2, 3\]"):
        detector.detect(red_square_frame())


@pytest.mark.parametrize(
    ("module", "message"),
    [(BoxesOnly(), "must return a tuple .* got a Tensor"), (FloatLabelIds(), "label_ids must be integers")],
)
def test_torchscript_model_breaking_the_output_contract_is_named(tmp_path, module, message):
    detector = TorchScriptDetector(save_model(module, tmp_path / "bad.pt"), labels=["chair"])
    with pytest.raises(DetectorOutputError, match=message):
        detector.detect(red_square_frame())


def test_missing_model_file_raises_detector_load_error_naming_the_path(tmp_path):
    missing = tmp_path / "nope.pt"
    with pytest.raises(DetectorLoadError, match="nope.pt"):
        TorchScriptDetector(missing, labels=["chair"])


def test_corrupt_model_file_raises_detector_load_error(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torchscript archive")
    with pytest.raises(DetectorLoadError, match="corrupt.pt"):
        TorchScriptDetector(corrupt, labels=["chair"])
