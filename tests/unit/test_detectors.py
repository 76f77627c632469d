"""Unit tests of the perception detectors (services/perception/detectors.py)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.perception.detectors import (
    DetectedObject,
    DetectorConfigError,
    DetectorLoadError,
    DetectorOutputError,
    FrameError,
    FrameView,
    NoisyDetector,
    SemanticDetector,
    TorchScriptDetector,
    build_detector,
)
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
    return FrameView(rgb, depth, semantic, labels, pose, CAMERA, frame_id)


def expected_surface_point(pose: Pose2D, column_px: float, depth_m: float) -> tuple[float, float]:
    """Independent geometry: a point at z-depth d on bearing b lies at range d / cos(b)."""
    bearing = math.atan((CAMERA.cx - column_px) / CAMERA.focal_px)
    range_m = depth_m / math.cos(bearing)
    return (
        pose.x_m + range_m * math.cos(pose.yaw_rad + bearing),
        pose.y_m + range_m * math.sin(pose.yaw_rad + bearing),
    )


# --- SemanticDetector ---------------------------------------------------------------------------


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
    frame = FrameView(np.zeros((H, W, 3), np.uint8), depth, semantic, labels, POSE_NORTH, CAMERA, 0)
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


def test_frame_arrays_that_do_not_fit_the_camera_are_rejected():
    with pytest.raises(FrameError, match="depth"):
        FrameView(
            np.zeros((H, W, 3), np.uint8), np.zeros((H, W + 1), np.float32),
            np.zeros((H, W), np.int32), {}, POSE_NORTH, CAMERA, 0,
        )
    with pytest.raises(FrameError, match="frame_id"):
        make_frame([], {}, frame_id=-1)
    with pytest.raises(FrameError, match="instance_labels"):
        make_frame([], {"7": "chair"})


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


# --- NoisyDetector ------------------------------------------------------------------------------

LABELS = ["chair", "sofa", "bed", "toilet", "tv"]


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


def test_miss_probability_one_drops_every_detection():
    noisy = NoisyDetector(SemanticDetector(), 1.0, 0.0, 0.0, LABELS, seed=1)
    assert noisy.detect(scene_frame()) == []


def test_zero_noise_returns_the_clean_detections():
    clean = SemanticDetector().detect(scene_frame())
    noisy = NoisyDetector(SemanticDetector(), 0.0, 0.0, 0.0, LABELS, seed=1)
    assert noisy.detect(scene_frame()) == clean


def test_miss_probability_half_drops_about_half_of_the_detections():
    noisy = NoisyDetector(SemanticDetector(), 0.5, 0.0, 0.0, LABELS, seed=2)
    kept = sum(len(noisy.detect(scene_frame(frame_id))) for frame_id in range(200))
    assert 0.4 * 600 < kept < 0.6 * 600


def test_false_label_probability_one_changes_every_label_and_lowers_confidence():
    clean = SemanticDetector().detect(scene_frame())
    noisy = NoisyDetector(SemanticDetector(), 0.0, 1.0, 0.0, LABELS, seed=3)
    for frame_id in range(20):
        dets = noisy.detect(scene_frame(frame_id))
        assert len(dets) == len(clean)
        by_box = {d.box_xyxy: d for d in dets}
        for original in clean:
            swapped = by_box[original.box_xyxy]
            assert swapped.label != original.label
            assert swapped.label in LABELS
            assert swapped.confidence < original.confidence
            assert (swapped.x_m, swapped.y_m) == (original.x_m, original.y_m)


def test_jitter_moves_positions_with_the_configured_spread():
    jitter_m = 0.3
    (clean,) = SemanticDetector().detect(make_frame([(1, (slice(40, 80), slice(70, 90)), 2.0)], {1: "chair"}))
    noisy = NoisyDetector(SemanticDetector(), 0.0, 0.0, jitter_m, LABELS, seed=4)
    offsets = []
    for frame_id in range(500):
        frame = make_frame([(1, (slice(40, 80), slice(70, 90)), 2.0)], {1: "chair"}, frame_id=frame_id)
        (det,) = noisy.detect(frame)
        offsets.append((det.x_m - clean.x_m, det.y_m - clean.y_m))
    offsets = np.array(offsets)
    assert np.abs(offsets.mean(axis=0)).max() < 0.05
    assert offsets.std(axis=0) == pytest.approx([jitter_m, jitter_m], rel=0.12)


def test_same_seed_and_frame_give_identical_noise_whatever_the_order():
    def make() -> NoisyDetector:
        return NoisyDetector(SemanticDetector(), 0.3, 0.3, 0.2, LABELS, seed=5)

    first, second = make(), make()
    forward = [first.detect(scene_frame(i)) for i in range(10)]
    backward = [second.detect(scene_frame(i)) for i in reversed(range(10))][::-1]
    assert forward == backward
    other_seed = NoisyDetector(SemanticDetector(), 0.3, 0.3, 0.2, LABELS, seed=6)
    assert [other_seed.detect(scene_frame(i)) for i in range(10)] != forward
    assert forward[0] != forward[1]  # a new frame draws new noise


@pytest.mark.parametrize(
    ("miss_prob", "false_label_prob", "jitter_m", "message"),
    [(1.5, 0.0, 0.0, "miss_prob"), (0.0, -0.1, 0.0, "false_label_prob"), (0.0, 0.0, -1.0, "jitter_m"),
     (float("nan"), 0.0, 0.0, "miss_prob")],
)
def test_noise_settings_out_of_range_are_rejected(miss_prob, false_label_prob, jitter_m, message):
    with pytest.raises(ValueError, match=message):
        NoisyDetector(SemanticDetector(), miss_prob, false_label_prob, jitter_m, LABELS, seed=0)


def test_false_labels_need_other_labels_to_swap_to():
    with pytest.raises(ValueError, match="two labels"):
        NoisyDetector(SemanticDetector(), 0.0, 0.5, 0.0, ["chair"], seed=0)


# --- TorchScriptDetector ------------------------------------------------------------------------

torch = pytest.importorskip("torch")
# torch 2.13 marks torch.jit as deprecated; TorchScript files are still the robot model format here.
pytestmark = pytest.mark.filterwarnings("ignore:.*torch\\.jit.*deprecated:DeprecationWarning")

RED = (1.0, 0.0, 0.0)


class ColourFinder(torch.nn.Module):
    """Tiny real model: the bounding box of the pixels of one colour, as one detection."""

    def __init__(self, colour: tuple[float, float, float], label_id: int, score: float) -> None:
        super().__init__()
        self.register_buffer("colour", torch.tensor(colour, dtype=torch.float32).view(3, 1, 1))
        self.label_id = label_id
        self.score = score

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        match = (image[0] - self.colour).abs().amax(dim=0) < 0.02
        where = torch.nonzero(match)
        if where.shape[0] == 0:
            return torch.zeros((0, 4)), torch.zeros((0,), dtype=torch.int64), torch.zeros((0,))
        ys = where[:, 0]
        xs = where[:, 1]
        box = torch.stack([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]).to(torch.float32).unsqueeze(0)
        return box, torch.tensor([self.label_id], dtype=torch.int64), torch.tensor([self.score])


class WrongShapes(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.zeros((2, 3)), torch.zeros((2,), dtype=torch.int64), torch.zeros((2,))


class BoxesOnly(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return torch.zeros((1, 4))


class FloatLabelIds(torch.nn.Module):
    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return torch.zeros((1, 4)), torch.zeros((1,)), torch.ones((1,))


def save_model(module: torch.nn.Module, path: Path) -> Path:
    torch.jit.script(module).save(str(path))
    return path


@pytest.fixture(scope="module")
def red_finder_path(tmp_path_factory) -> Path:
    return save_model(ColourFinder(RED, label_id=1, score=0.9), tmp_path_factory.mktemp("models") / "red.pt")


def red_square_frame() -> FrameView:
    rgb = np.full((H, W, 3), 90, dtype=np.uint8)
    rgb[50:70, 100:120] = (255, 0, 0)
    frame = make_frame([], {}, rgb=rgb)
    frame.depth[:, :] = 4.0  # far wall
    frame.depth[50:70, 100:120] = 2.5  # the square
    frame.depth[50:52, 100:120] = 0.0  # a few holes
    return frame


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
    read_only = FrameView(rgb, frame.depth, frame.semantic, {}, frame.pose, CAMERA, 0)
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


# --- build_detector -----------------------------------------------------------------------------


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


def test_detected_object_is_immutable():
    det = DetectedObject("chair", (0, 0, 1, 1), 4, 0.0, 0.0, 1.0, 1.0)
    with pytest.raises(AttributeError):
        det.label = "sofa"  # type: ignore[misc]
