"""The noise wrapper (services/perception/noisy.py): missed detections, false labels and jitter at the
configured rates, the same for the same seed and frame."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.noisy import NoisyDetector
from services.perception.semantic import SemanticDetector
from tests.unit.detector_frames import make_frame, scene_frame

LABELS = ["chair", "sofa", "bed", "toilet", "tv"]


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
