"""A detector backed by a TorchScript model run on the RGB image, as a robot would."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.perception.detection import (
    DetectedObject,
    DetectorConfigError,
    DetectorLoadError,
    DetectorOutputError,
    FrameView,
    locate_boxes,
)


class TorchScriptDetector:
    """Detector backed by a TorchScript model, for a real robot.

    Model contract:

    - input: one float32 tensor ``[1, 3, H, W]``, RGB, values in [0, 1], on ``device``;
    - output: a tuple ``(boxes, label_ids, scores)`` with ``boxes`` float ``[N, 4]`` as
      (x0, y0, x1, y1) in continuous pixel coordinates (pixel i spans [i, i + 1), the torchvision
      convention), ``label_ids`` int64 ``[N]`` indexing ``labels`` and ``scores`` float ``[N]``.

    Detections with ``score >= score_threshold``, a valid label id and a finite, non-empty box are
    kept. Each is located at the median valid depth inside its box, seen at the box's centre
    column; ``mask_px`` is the box's area in pixels and ``confidence`` its score. Boxes without any
    valid depth are skipped.
    """

    needs_segmentation = False

    def __init__(
        self,
        model_path: str | Path,
        labels: Sequence[str],
        score_threshold: float = 0.5,
        device: str = "cpu",
    ) -> None:
        import torch  # imported here: torch takes seconds to import and only this detector needs it

        self.model_path = Path(model_path)
        self.labels: tuple[str, ...] = tuple(labels)
        if not self.labels:
            raise DetectorConfigError("labels must name at least one category")
        self.score_threshold = float(score_threshold)
        if not math.isfinite(self.score_threshold):
            raise DetectorConfigError(f"score_threshold must be finite, got {score_threshold}")
        try:
            self.device = torch.device(device)
        except RuntimeError as exc:
            raise DetectorConfigError(f"unknown torch device {device!r}: {exc}") from exc
        if not self.model_path.is_file():
            raise DetectorLoadError(f"TorchScript model file not found: {self.model_path}")
        try:
            model = torch.jit.load(str(self.model_path), map_location=self.device)
        except Exception as exc:  # torch raises RuntimeError/ValueError/zip errors for bad files
            raise DetectorLoadError(f"cannot load TorchScript model {self.model_path}: {exc}") from exc
        self.model = model.eval()

    def _run_model(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        with torch.inference_mode():
            if not (rgb.flags.c_contiguous and rgb.flags.writeable):
                rgb = np.array(rgb, order="C")  # frames decoded from the wire are read-only views
            image = torch.from_numpy(rgb).to(self.device)
            image = image.permute(2, 0, 1).unsqueeze(0).to(torch.float32).div_(255.0)
            output = self.model(image)
        return self._check_output(output)

    def _check_output(self, output: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import torch

        where = f"TorchScript model {self.model_path}"
        boxes, label_ids, scores = _output_tensors(where, output)
        _check_output_shapes(where, boxes, label_ids, scores)
        _check_output_dtypes(where, boxes, label_ids, scores)
        return (
            boxes.detach().cpu().to(torch.float64).numpy(),
            label_ids.detach().cpu().to(torch.int64).numpy(),
            scores.detach().cpu().to(torch.float64).numpy(),
        )

    def detect(self, frame: FrameView) -> list[DetectedObject]:
        boxes, label_ids, scores = self._run_model(frame.rgb)
        return locate_boxes(frame, boxes, label_ids, scores, self.labels, self.score_threshold)


# The model's output contract (TorchScriptDetector's docstring), checked in a fixed order so that the first
# broken rule is the one named: a 3-tuple of tensors, then one label id and score per box, then element types.


def _output_tensors(where: str, output: Any) -> tuple[Any, Any, Any]:
    import torch

    if not isinstance(output, (tuple, list)) or len(output) != 3:
        kind = type(output).__name__
        if isinstance(output, (tuple, list)):
            kind += f" of length {len(output)}"
        raise DetectorOutputError(f"{where} must return a tuple (boxes, label_ids, scores), got a {kind}")
    names = ("boxes", "label_ids", "scores")
    for name, tensor in zip(names, output):
        if not isinstance(tensor, torch.Tensor):
            raise DetectorOutputError(f"{where}: {name} must be a tensor, got {type(tensor).__name__}")
    boxes, label_ids, scores = output
    return boxes, label_ids, scores


def _check_output_shapes(where: str, boxes: Any, label_ids: Any, scores: Any) -> None:
    if boxes.dim() != 2 or boxes.shape[1] != 4:
        raise DetectorOutputError(f"{where}: boxes must have shape [N, 4], got {list(boxes.shape)}")
    n = boxes.shape[0]
    if label_ids.dim() != 1 or label_ids.shape[0] != n:
        raise DetectorOutputError(
            f"{where}: label_ids must have shape [{n}] (one per box), got {list(label_ids.shape)}"
        )
    if scores.dim() != 1 or scores.shape[0] != n:
        raise DetectorOutputError(
            f"{where}: scores must have shape [{n}] (one per box), got {list(scores.shape)}"
        )


def _check_output_dtypes(where: str, boxes: Any, label_ids: Any, scores: Any) -> None:
    import torch

    if not boxes.is_floating_point():
        raise DetectorOutputError(f"{where}: boxes must be floating point pixels, got {boxes.dtype}")
    if label_ids.is_floating_point() or label_ids.is_complex() or label_ids.dtype == torch.bool:
        raise DetectorOutputError(f"{where}: label_ids must be integers, got {label_ids.dtype}")
    if not scores.is_floating_point():
        raise DetectorOutputError(f"{where}: scores must be floating point, got {scores.dtype}")
