"""The real detector on real photographs (scikit-image's sample images, taken with cameras): it finds the
person, the cat and the cup where a person marks them, locates them from depth, and refuses model files it
cannot load."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from skimage import data

from services.perception.detection import DetectorConfigError, DetectorLoadError, FrameView
from services.perception.ssd import COCO_LABELS, SsdMobileNetDetector, packaged_model
from shared.geometry import CameraModel, Pose2D


@pytest.fixture(scope="module")
def detector() -> SsdMobileNetDetector:
    return SsdMobileNetDetector(score_threshold=0.5)


def _frame(rgb: np.ndarray, depth_m: float = 2.0) -> FrameView:
    height, width = rgb.shape[:2]
    camera = CameraModel(width_px=width, height_px=height, hfov_deg=70.0, min_depth_m=0.3, max_depth_m=10.0)
    return FrameView(np.ascontiguousarray(rgb[:, :, :3]), np.full((height, width), depth_m, np.float32),
                     Pose2D(0.0, 0.0, 0.0), camera, 0)


def _iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    w = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    area = lambda r: (r[2] - r[0]) * (r[3] - r[1])  # noqa: E731
    return w * h / (area(a) + area(b) - w * h)


# each photograph's object as a person marks it by eye (x0, y0, x1, y1)
@pytest.mark.parametrize("photo, label, marked", [
    ("astronaut", "person", (0, 10, 365, 511)),  # Eileen Collins, head to the bottom of the frame
    ("chelsea", "cat", (0, 0, 400, 299)),
    ("coffee", "cup", (170, 15, 410, 245)),  # the cup without its handle
])
def test_the_object_of_a_photograph_is_found_where_a_person_marks_it(detector, photo, label, marked):
    found = detector.detect(_frame(getattr(data, photo)()))
    best = max((d for d in found if d.label == label), key=lambda d: d.confidence, default=None)
    assert best is not None, f"no {label} in {photo}: {[(d.label, round(d.confidence, 2)) for d in found]}"
    print(f"\n{photo}: {label} {best.confidence:.2f} at {best.box_xyxy}, IoU {_iou(best.box_xyxy, marked):.2f} with "
          f"the marked box; all: {[(d.label, round(d.confidence, 2)) for d in found]}")
    assert best.confidence >= 0.5 and _iou(best.box_xyxy, marked) >= 0.7
    # located two metres ahead (z-depth), on the bearing of the box's centre
    assert best.depth_m == pytest.approx(2.0) and best.x_m == pytest.approx(2.0)
    assert abs(best.y_m) < 2.0 * math.tan(math.radians(35))


def test_a_grey_image_gives_no_detections(detector):
    found = detector.detect(_frame(np.full((240, 320, 3), 128, np.uint8)))
    assert found == []


def test_labels_are_the_coco_names_the_benchmark_uses():
    assert {"chair", "couch", "bed", "toilet", "tv", "potted plant", "dining table"} <= set(COCO_LABELS.values())


def test_packaged_weights_whose_checksum_differs_are_refused(monkeypatch):
    import services.perception.ssd as ssd

    monkeypatch.setitem(ssd.PACKAGED_FILES, "frozen_inference_graph.pb", "0" * 64)
    with pytest.raises(DetectorLoadError, match="SHA-256"):
        SsdMobileNetDetector()


def test_model_files_it_cannot_load_are_refused_and_a_users_own_file_loads(tmp_path):
    model, config = packaged_model()
    with pytest.raises(DetectorConfigError, match="both"):
        SsdMobileNetDetector(model_path=model)
    broken = tmp_path / "graph.pb"
    broken.write_bytes(b"not a graph")
    with pytest.raises(DetectorLoadError, match="cannot load"):
        SsdMobileNetDetector(model_path=broken, config_path=config)
    with pytest.raises(DetectorLoadError, match="not found"):
        SsdMobileNetDetector(model_path=tmp_path / "missing.pb", config_path=config)
    copy = tmp_path / "copy.pb"
    shutil.copy(model, copy)
    assert SsdMobileNetDetector(model_path=copy, config_path=config).labels  # a user's own file loads
