"""Mapping's pairing of frames with their detections when they arrive out of order, on a real bus session.

The router forwards a large frame to mapping and to perception independently, and perception answers
within milliseconds, so a frame's detections can reach mapping before the frame that opens their episode.
Dropping them made the frame wait out the whole detections wait (30 s in lockstep) and be mapped blind.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.mapping.service import EARLY_DETECTIONS_EPISODES, MappingService
from shared.bus import Inbox
from shared.config import BusSettings, MappingSettings
from shared.geometry import CameraModel, Pose2D
from shared.keys import Stream, key_expr
from shared.messages import CameraInfo, Detection, Detections, Frame, MapGrid, WirePose, decode
from shared.runner import ServiceContext, ServiceMetrics

pytestmark = pytest.mark.integration

ROBOT = "order2"
POSE = WirePose.of(Pose2D(0.0, 0.0, 0.0))


@pytest.fixture()
def mapping(session) -> MappingService:
    service = MappingService(MappingSettings(detections_wait_s=30.0))
    service.setup(ServiceContext("mapping", BusSettings(robot_id=ROBOT), session, ServiceMetrics("mapping"), Inbox()))
    return service


def _frame(episode_id: str, frame_id: int) -> Frame:
    camera = CameraModel(width_px=16, height_px=12)
    return Frame(robot_id=ROBOT, seq=frame_id, stamp_s=0.0, episode_id=episode_id, frame_id=frame_id, step=frame_id,
                 pose=POSE, camera=CameraInfo.of(camera), rgb=np.zeros((12, 16, 3), np.uint8),
                 depth=np.full((12, 16), 2.5, np.float32))


def _detections(episode_id: str, frame_id: int, label: str = "chair") -> Detections:
    chair = Detection(label=label, box_xyxy=[2, 2, 6, 6], mask_px=25, x_m=2.0, y_m=0.5, depth_m=2.0, confidence=0.9)
    return Detections(robot_id=ROBOT, seq=frame_id, stamp_s=0.0, episode_id=episode_id, frame_id=frame_id, pose=POSE,
                      detections=[chair])


def _count(counter) -> float:
    return next(s.value for m in counter.collect() for s in m.samples if s.name.endswith("_total"))


def test_detections_that_overtake_the_first_frame_of_their_episode_are_mapped_with_it(mapping, session):
    grids: list[MapGrid] = []
    sub = session.declare_subscriber(key_expr(ROBOT, Stream.MAP_GRID),
                                     lambda s: grids.append(decode(s.payload.to_bytes(), MapGrid)))
    try:
        mapping.on_detections(_detections("ep-1", 0))  # no episode mapped yet
        mapping.on_frame(_frame("ep-1", 0))
        mapping.on_frame(_frame("ep-1", 1))
        mapping.on_detections(_detections("ep-1", 1))  # the usual order
        mapping.on_detections(_detections("ep-2", 0, label="bed"))  # the next episode's, while ep-1 is mapped
        mapping.on_frame(_frame("ep-2", 0))
        deadline = time.monotonic() + 5
        while len(grids) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        sub.undeclare()
    # each frame was mapped at once, with its detections, not after the 30 s wait
    assert [(g.episode_id, g.frame_id, g.without_detections) for g in grids] == \
        [("ep-1", 0, False), ("ep-1", 1, False), ("ep-2", 0, False)]
    assert mapping.frames == {} and [i.label for i in mapping.map.instances.instances()] == ["bed"]
    assert (_count(mapping.early), _count(mapping.missing_detections), _count(mapping.stale)) == (2, 0, 0)


def test_detections_of_finished_episodes_are_stale_and_of_episodes_that_never_start_forgotten(mapping):
    mapping.on_frame(_frame("ep-1", 0))
    mapping.on_detections(_detections("ep-1", 0))
    mapping.on_frame(_frame("ep-2", 0))  # ep-1 is over
    mapping.on_detections(_detections("ep-1", 1))
    assert _count(mapping.stale) == 1 and "ep-1" not in mapping.early_detections
    for index in range(10):
        mapping.on_detections(_detections(f"never-{index}", 0))
    assert len(mapping.early_detections) == EARLY_DETECTIONS_EPISODES and "never-9" in mapping.early_detections
    assert mapping.frames == {0: mapping.frames[0]}  # ep-2's frame still waits for its own detections
