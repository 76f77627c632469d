"""Perception shell: frames in, located detections out (docs/architecture.md, "Services and data flow")."""

from __future__ import annotations

import logging
import time
from typing import Any

from prometheus_client import Counter, Histogram

from services.perception.detectors import Detector, FrameError, FrameView, build_detector
from shared.config import PerceptionSettings
from shared.keys import Stream
from shared.messages import Detection, Detections, Frame, WirePose
from shared.runner import ServiceContext, ServiceShell

log = logging.getLogger(__name__)


def detector_from_settings(settings: PerceptionSettings) -> Detector:
    """Build the configured detector; a missing model file fails here, at start, with its path."""
    options: dict[str, Any]
    if settings.detector == "torchscript":
        if settings.model_path is None:
            raise ValueError("LFG_PERCEPTION_MODEL_PATH is required for the torchscript detector")
        labels = [label.strip() for label in settings.model_labels.split(",") if label.strip()]
        options = {"model_path": settings.model_path, "labels": labels, "score_threshold": settings.score_threshold}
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

    def setup(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.detections_total = Counter("lfg_perception_detections_total", "Detections published", ["label"],
                                        registry=ctx.registry)
        self.frame_errors = Counter("lfg_perception_frame_errors_total", "Frames the detector refused",
                                    registry=ctx.registry)
        self.detect_seconds = Histogram("lfg_perception_detect_seconds", "Detector time per frame",
                                        registry=ctx.registry)
        ctx.subscribe(Stream.FRAME, self.on_frame)

    def on_frame(self, frame: Frame) -> None:
        started = time.perf_counter()
        try:
            view = FrameView(rgb=frame.rgb, depth=frame.depth, semantic=frame.semantic,
                             instance_labels=frame.instance_labels, pose=frame.pose.to_pose(),
                             camera=frame.camera.to_camera(), frame_id=frame.frame_id)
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
        self.ctx.publish(Stream.DETECTIONS, Detections, episode_id=frame.episode_id, frame_id=frame.frame_id,
                         pose=WirePose.of(frame.pose.to_pose()), detections=detections)
        self.frames += 1
        self.last = {"episode_id": frame.episode_id, "frame_id": frame.frame_id,
                     "labels": sorted({d.label for d in detections})}

    def state(self) -> dict[str, Any]:
        return {"service": self.name, "detector": self.settings.detector, "frames": self.frames,
                "detect_ms_mean": round(1000 * self.detect_s_total / max(1, self.frames), 3), "last": self.last}
