"""The ground-truth semantic detector (services/perception/semantic.py): boxes, pixel counts and positions
of the labelled instances of a frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.perception.detection import DetectorConfigError, FrameError, FrameView
from services.perception.semantic import SemanticDetector
from shared.geometry import Pose2D
from tests.unit.detector_frames import CAMERA, POSE_NORTH, H, W, expected_surface_point, make_frame, scene_frame


def test_instance_straight_ahead_is_located_two_metres_in_front_of_the_agent():
    frame = make_frame([(7, (slice(40, 80), slice(70, 90)), 2.0)], {7: "chair"})
    (det,) = SemanticDetector().detect(frame)
    assert det.label == "chair"
    assert det.box_xyxy == (70, 40, 89, 79)
    assert det.mask_px == 20 * 40
    assert det.depth_m == pytest.approx(2.0)
    assert det.x_m == pytest.approx(1.0, abs=0.02)
    assert det.y_m == pytest.approx(4.0, abs=0.02)
    assert det.confidence == 1.0


def test_off_axis_instance_lies_on_its_median_column_bearing():
    pose = Pose2D(-3.0, 0.5, 0.4)
    frame = make_frame([(3, (slice(10, 30), slice(10, 20)), 3.0)], {3: "sofa"}, pose=pose)
    (det,) = SemanticDetector().detect(frame)
    x_m, y_m = expected_surface_point(pose, 14.5, 3.0)  # median of columns 10..19
    assert (det.x_m, det.y_m) == pytest.approx((x_m, y_m), abs=1e-6)


def test_two_instances_give_two_detections_sorted_by_label():
    frame = make_frame(
        [(5, (slice(20, 60), slice(0, 30)), 1.5), (9, (slice(50, 90), slice(120, 150)), 4.0)],
        {5: "toilet", 9: "bed"},
    )
    dets = SemanticDetector().detect(frame)
    assert [d.label for d in dets] == ["bed", "toilet"]
    assert dets[0].box_xyxy == (120, 50, 149, 89)
    assert dets[1].box_xyxy == (0, 20, 29, 59)
    assert dets[0].depth_m == pytest.approx(4.0)
    # The bed is to the right of a north-facing agent, i.e. east of it.
    assert dets[0].x_m > POSE_NORTH.x_m + 1.0


def test_ids_missing_from_instance_labels_and_id_zero_are_ignored():
    frame = make_frame(
        [(4, (slice(0, 40), slice(0, 40)), 2.0), (11, (slice(60, 100), slice(60, 100)), 2.0)],
        {11: "tv", 0: "nothing"},
    )
    dets = SemanticDetector().detect(frame)
    assert [d.label for d in dets] == ["tv"]


def test_instance_without_valid_depth_is_skipped():
    frame = make_frame(
        [(1, (slice(0, 40), slice(0, 40)), 0.0), (2, (slice(60, 100), slice(60, 100)), 2.5)],
        {1: "chair", 2: "sink"},
    )
    assert [d.label for d in SemanticDetector().detect(frame)] == ["sink"]


def test_depth_median_uses_only_valid_readings_of_the_instance():
    frame = make_frame([(1, (slice(0, 40), slice(0, 40)), 2.0)], {1: "oven"})
    frame.depth[0:10, 0:40] = 0.0  # holes
    frame.depth[10:20, 0:40] = 9.0  # beyond range
    frame.depth[20:25, 0:40] = 3.0
    valid = frame.depth[0:40, 0:40]
    expected = np.median(valid[(valid >= CAMERA.min_depth_m) & (valid <= CAMERA.max_depth_m)])
    (det,) = SemanticDetector().detect(frame)
    assert det.depth_m == pytest.approx(expected)
    assert det.mask_px == 40 * 40  # the pixel count is of the mask, depth or not


def test_boxes_and_pixel_counts_match_opencv_on_irregular_masks():
    rng = np.random.default_rng(3)
    semantic = np.zeros((H, W), dtype=np.int32)
    for instance_id in range(1, 8):
        centre = (int(rng.integers(10, W - 10)), int(rng.integers(10, H - 10)))
        axes = (int(rng.integers(3, 25)), int(rng.integers(3, 25)))
        cv2.ellipse(semantic, centre, axes, float(rng.uniform(0, 180)), 0, 360, instance_id, -1)
    depth = rng.uniform(0.6, 4.9, size=(H, W)).astype(np.float32)
    labels = {i: f"class{i}" for i in range(1, 8)}
    frame = FrameView(np.zeros((H, W, 3), np.uint8), depth, POSE_NORTH, CAMERA, 0, semantic=semantic,
                      instance_labels=labels)
    dets = {d.label: d for d in SemanticDetector(min_mask_px=1).detect(frame)}
    visible = [i for i in labels if (semantic == i).any()]
    assert sorted(dets) == sorted(labels[i] for i in visible)
    for instance_id in visible:
        mask = (semantic == instance_id).astype(np.uint8)
        x, y, w, h = cv2.boundingRect(mask)
        det = dets[labels[instance_id]]
        assert det.box_xyxy == (x, y, x + w - 1, y + h - 1)
        assert det.mask_px == cv2.countNonZero(mask)
        assert det.depth_m == pytest.approx(float(np.median(depth[mask > 0])))
        cols = np.nonzero(mask)[1]
        x_m, y_m = expected_surface_point(POSE_NORTH, float(np.median(cols)), det.depth_m)
        assert (det.x_m, det.y_m) == pytest.approx((x_m, y_m), abs=1e-6)


def test_instances_smaller_than_min_mask_px_are_dropped():
    frame = make_frame(
        [(1, (slice(0, 4), slice(0, 4)), 2.0), (2, (slice(60, 100), slice(60, 100)), 2.0)],
        {1: "cup", 2: "bed"},
    )
    assert [d.label for d in SemanticDetector(min_mask_px=20).detect(frame)] == ["bed"]
    assert [d.label for d in SemanticDetector(min_mask_px=16).detect(frame)] == ["bed", "cup"]


def test_max_detections_keeps_the_largest_instances():
    instances = [(i + 1, (slice(0, 10 + 10 * i), slice(20 * i, 20 * i + 10)), 2.0) for i in range(5)]
    frame = make_frame(instances, {i + 1: f"obj{i}" for i in range(5)})
    dets = SemanticDetector(max_detections=2).detect(frame)
    assert [d.label for d in dets] == ["obj3", "obj4"]


def test_instance_ids_far_beyond_lookup_table_range_are_still_found():
    big = 10**9
    frame = make_frame([(big, (slice(40, 80), slice(70, 90)), 2.0)], {big: "vase", -5: "clock"})
    (det,) = SemanticDetector().detect(frame)
    assert det.label == "vase" and det.mask_px == 800


def test_frame_without_labelled_instances_gives_no_detections():
    assert SemanticDetector().detect(make_frame([], {})) == []


def test_semantic_detector_settings_are_validated():
    with pytest.raises(DetectorConfigError):
        SemanticDetector(min_mask_px=0)
    with pytest.raises(DetectorConfigError):
        SemanticDetector(max_detections=0)


def test_semantic_detector_finds_ten_instances_side_by_side():
    instances = [(i + 1, (slice(30, 90), slice(15 * i, 15 * i + 14)), 1.0 + 0.3 * i) for i in range(10)]
    frame = make_frame(instances, {i + 1: f"obj{i % 4}" for i in range(10)})
    found = SemanticDetector().detect(frame)
    assert len(found) == 10
    assert sorted(d.box_xyxy[0] for d in found) == [15 * i for i in range(10)]


def test_the_semantic_detector_needs_a_segmentation_and_says_so():
    frame = scene_frame()
    camera_only = FrameView(frame.rgb, frame.depth, frame.pose, frame.camera, frame.frame_id)
    detector = SemanticDetector()
    assert detector.needs_segmentation
    with pytest.raises(FrameError, match="segmentation"):
        detector.detect(camera_only)
