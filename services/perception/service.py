"""Perception shell: frames in, located detections out (docs/architecture.md, "Services and data flow").

A detector that reads a segmentation (the semantic one) gets each frame joined with the segmentation of
the same frame, which comes on its own stream and may arrive before or after it. A frame whose
segmentation has not come within `LFG_PERCEPTION_SEGMENTATION_WAIT_S` is answered with no detections, so
mapping does not wait for it.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from prometheus_client import Counter, Histogram

from services.perception.detectors import Detector, FrameError, FrameView, build_detector
from shared.config import PerceptionSettings
from shared.keys import Stream
from shared.messages import Detection, Detections, Frame, Segmentation, WirePose
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)

MAX_WAITING = 16  # frames (and segmentations) waiting for their other half; older ones give way
FrameKey = tuple[str, int]  # episode id, frame id


def detector_from_settings(settings: PerceptionSettings) -> Detector:
    """Build the configured detector; a missing model file fails here, at start, with its path."""
    options: dict[str, Any]
    if settings.detector == "torchscript":
        if settings.model_path is None:
            raise ValueError("LFG_PERCEPTION_MODEL_PATH is required for the torchscript detector")
        labels = [label.strip() for label in settings.model_labels.split(",") if label.strip()]
        options = {"model_path": settings.model_path, "labels": labels, "score_threshold": settings.score_threshold}
    elif settings.detector == "ssd":  # the packaged weights unless the user names a model
        options = {"score_threshold": settings.score_threshold}
        if settings.model_path is not None:
            options |= {"model_path": settings.model_path, "config_path": settings.model_config_path}
    else:
        options = {"min_mask_px": settings.min_mask_px}
    noisy = settings.noise_miss_prob or settings.noise_false_label_prob or settings.noise_jitter_m
    noise = None
    if noisy:
        noise = {"miss_prob": settings.noise_miss_prob, "false_label_prob": settings.noise_false_label_prob,
                 "jitter_m": settings.noise_jitter_m, "seed": settings.noise_seed,
                 "labels": tuple(label.strip() for label in settings.noise_labels.split(",") if label.strip())}
    return build_detector(settings.detector, noise=noise, **options)


class PerceptionService(ServiceShell):
    name = "perception"

    def __init__(self, settings: PerceptionSettings) -> None:
        self.settings = settings
        self.detector = detector_from_settings(settings)
        self.frames = 0
        self.last: dict[str, Any] = {}
        self.detect_s_total = 0.0
        self.waiting_frames: dict[FrameKey, tuple[Frame, float]] = {}
        self.waiting_segmentations: dict[FrameKey, Segmentation] = {}

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.detections_total = Counter("lfg_perception_detections_total", "Detections published", ["label"],
                                        registry=ctx.registry)
        self.frame_errors = Counter("lfg_perception_frame_errors_total", "Frames the detector refused",
                                    registry=ctx.registry)
        self.detect_seconds = Histogram("lfg_perception_detect_seconds", "Detector time per frame",
                                        registry=ctx.registry)
        self.unsegmented = Counter("lfg_perception_frames_without_segmentation_total", "Frames answered with no "
                                   "detections: their segmentation did not come in time", registry=ctx.registry)
        ctx.subscribe(Stream.FRAME, self.on_frame)
        if self.detector.needs_segmentation:
            ctx.subscribe(Stream.SEGMENTATION, self.on_segmentation)

    def on_frame(self, frame: Frame) -> None:
        if not self.detector.needs_segmentation:
            self._detect(frame, None)
            return
        key = (frame.episode_id, frame.frame_id)
        if key in self.waiting_segmentations:
            self._detect(frame, self.waiting_segmentations.pop(key))
        else:
            self._wait(self.waiting_frames, key, (frame, time.monotonic()))

    def on_segmentation(self, segmentation: Segmentation) -> None:
        key = (segmentation.episode_id, segmentation.frame_id)
        if key in self.waiting_frames:
            self._detect(self.waiting_frames.pop(key)[0], segmentation)
        else:
            self._wait(self.waiting_segmentations, key, segmentation)

    @staticmethod
    def _wait(waiting: dict, key: FrameKey, item: Any) -> None:
        waiting[key] = item
        while len(waiting) > MAX_WAITING:
            waiting.pop(next(iter(waiting)))

    def tick(self, now_s: float) -> None:
        for key, (frame, arrived_s) in list(self.waiting_frames.items()):
            if now_s - arrived_s > self.settings.segmentation_wait_s:
                del self.waiting_frames[key]
                self.unsegmented.inc()
                self._publish(frame, [])

    def _detect(self, frame: Frame, segmentation: Segmentation | None) -> None:
        started = time.perf_counter()
        try:
            camera = frame.camera.to_camera()
            view = FrameView(rgb=frame.rgb, depth=frame.depth, pose=frame.pose.to_pose(), camera=camera,
                             frame_id=frame.frame_id,
                             semantic=segmentation.instance_ids if segmentation else None,
                             instance_labels=segmentation.labels if segmentation else None)
        except FrameError as exc:
            self.frame_errors.inc()
            log.warning("frame refused", extra={"frame_id": frame.frame_id, "detail": str(exc)})
            return
        found = self.detector.detect(view)
        elapsed = time.perf_counter() - started
        self.detect_seconds.observe(elapsed)
        self.detect_s_total += elapsed
        detections = [Detection(label=d.label, box_xyxy=[int(v) for v in d.box_xyxy], mask_px=int(d.mask_px),
                                x_m=float(d.x_m), y_m=float(d.y_m), depth_m=float(d.depth_m),
                                confidence=float(min(1.0, max(0.0, d.confidence)))) for d in found]
        for d in detections:
            self.detections_total.labels(d.label).inc()
        self._publish(frame, detections)

    def _publish(self, frame: Frame, detections: list[Detection]) -> None:
        self.ctx.publish(Stream.DETECTIONS, Detections, episode_id=frame.episode_id, frame_id=frame.frame_id,
                         pose=WirePose.of(frame.pose.to_pose()), detections=detections)
        self.frames += 1
        self.last = {"episode_id": frame.episode_id, "frame_id": frame.frame_id,
                     "labels": sorted({d.label for d in detections})}

    def state(self) -> dict[str, Any]:
        return {"service": self.name, "detector": self.settings.detector, "frames": self.frames,
                "waiting_for_segmentation": len(self.waiting_frames),
                "detect_ms_mean": round(1000 * self.detect_s_total / max(1, self.frames), 3), "last": self.last}
