"""Object instances and the semantic grid (docs/method.md, "Object instances and clusters"; the paper's parseObjects).

Detections arrive as (label, x_m, y_m, confidence) world points, several per frame. Repeated
sightings of one object are merged into one instance so that clustering (clusters.py) sees one
centre per object, as parseObjects hands "the cluster centers among each class" to clusterObjects.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.geometry import GridSpec

from .grid import MappingInputError

DEFAULT_MERGE_RADIUS_M = 0.6
NO_LABEL = -1
_INITIAL_CAPACITY = 16
_SAVED_COLUMNS = ("ids", "x_m", "y_m", "sightings", "last_seen_step", "max_confidence")


class InvalidDetectionError(MappingInputError):
    """A detection with an empty label, non-finite position or confidence outside [0, 1]."""


class UnknownLabelError(MappingInputError):
    """A label the semantic grid was not built with."""


@dataclass(frozen=True)
class ObjectInstance:
    """One object on the map: the running mean of the positions it was seen at."""

    id: int
    label: str
    x_m: float
    y_m: float
    sightings: int
    last_seen_step: int
    max_confidence: float


class _LabelInstances:
    """Growable column store of the instances of one label (so a merge is one vectorised scan)."""

    def __init__(self) -> None:
        self.count = 0
        self.ids = np.zeros(_INITIAL_CAPACITY, dtype=np.int64)
        self.x_m = np.zeros(_INITIAL_CAPACITY)
        self.y_m = np.zeros(_INITIAL_CAPACITY)
        self.sightings = np.zeros(_INITIAL_CAPACITY, dtype=np.int64)
        self.last_seen_step = np.zeros(_INITIAL_CAPACITY, dtype=np.int64)
        self.max_confidence = np.zeros(_INITIAL_CAPACITY)

    def nearest(self, x_m: float, y_m: float) -> tuple[int, float]:
        """Index of the nearest instance and its squared distance (-1, inf when there is none)."""
        if self.count == 0:
            return -1, math.inf
        d2 = (self.x_m[: self.count] - x_m) ** 2 + (self.y_m[: self.count] - y_m) ** 2
        i = int(np.argmin(d2))
        return i, float(d2[i])

    def merge(self, i: int, x_m: float, y_m: float, confidence: float, step: int) -> None:
        n = self.sightings[i] + 1
        self.x_m[i] += (x_m - self.x_m[i]) / n
        self.y_m[i] += (y_m - self.y_m[i]) / n
        self.sightings[i] = n
        self.last_seen_step[i] = max(int(self.last_seen_step[i]), step)
        self.max_confidence[i] = max(float(self.max_confidence[i]), confidence)

    def append(self, instance_id: int, x_m: float, y_m: float, confidence: float, step: int) -> None:
        if self.count == self.ids.shape[0]:
            for name in ("ids", "x_m", "y_m", "sightings", "last_seen_step", "max_confidence"):
                column = getattr(self, name)
                setattr(self, name, np.concatenate((column, np.zeros_like(column))))
        i = self.count
        self.ids[i] = instance_id
        self.x_m[i] = x_m
        self.y_m[i] = y_m
        self.sightings[i] = 1
        self.last_seen_step[i] = step
        self.max_confidence[i] = confidence
        self.count += 1

    def as_instances(self, label: str) -> list[ObjectInstance]:
        return [
            ObjectInstance(
                id=int(self.ids[i]),
                label=label,
                x_m=float(self.x_m[i]),
                y_m=float(self.y_m[i]),
                sightings=int(self.sightings[i]),
                last_seen_step=int(self.last_seen_step[i]),
                max_confidence=float(self.max_confidence[i]),
            )
            for i in range(self.count)
        ]


class InstanceMap:
    """Object instances of one episode, merged by label and distance.

    A detection joins the nearest instance of its label within ``merge_radius_m`` (running mean
    position) or starts a new instance; ids count up from 1. Detections of one frame are merged
    one after the other, so two same-label objects closer than the radius become one instance.
    """

    def __init__(self, merge_radius_m: float = DEFAULT_MERGE_RADIUS_M) -> None:
        if not (merge_radius_m >= 0.0 and math.isfinite(merge_radius_m)):
            raise MappingInputError(f"merge_radius_m must be finite and >= 0, got {merge_radius_m}")
        self.merge_radius_m = merge_radius_m
        self._by_label: dict[str, _LabelInstances] = {}
        self._next_id = 1

    def update(self, detections: Iterable[tuple[str, float, float, float]], step: int) -> list[int]:
        """Merge one frame's detections; returns the instance id each detection went to.

        The whole batch is validated before any of it is applied, so a bad detection leaves
        the map unchanged.
        """
        batch = [self._validated(d) for d in detections]
        radius2 = self.merge_radius_m**2
        assigned: list[int] = []
        for label, x_m, y_m, confidence in batch:
            store = self._by_label.setdefault(label, _LabelInstances())
            i, d2 = store.nearest(x_m, y_m)
            if i >= 0 and d2 <= radius2:
                store.merge(i, x_m, y_m, confidence, step)
                assigned.append(int(store.ids[i]))
            else:
                store.append(self._next_id, x_m, y_m, confidence, step)
                assigned.append(self._next_id)
                self._next_id += 1
        return assigned

    @staticmethod
    def _validated(detection: tuple[str, float, float, float]) -> tuple[str, float, float, float]:
        try:
            label, x_m, y_m, confidence = detection
            x_m, y_m, confidence = float(x_m), float(y_m), float(confidence)
        except (TypeError, ValueError) as exc:
            raise InvalidDetectionError(f"detection must be (label, x_m, y_m, confidence), got {detection!r}") from exc
        if not isinstance(label, str) or not label:
            raise InvalidDetectionError(f"detection label must be a non-empty string, got {label!r}")
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise InvalidDetectionError(f"detection position must be finite, got ({x_m}, {y_m}) for {label!r}")
        if not 0.0 <= confidence <= 1.0:
            raise InvalidDetectionError(f"detection confidence must be in [0, 1], got {confidence} for {label!r}")
        return label, x_m, y_m, confidence

    def instances(self) -> list[ObjectInstance]:
        """All instances in id order."""
        every = [inst for label, store in self._by_label.items() for inst in store.as_instances(label)]
        return sorted(every, key=lambda inst: inst.id)

    def of_label(self, label: str) -> list[ObjectInstance]:
        """Instances of one label in id order (empty for a label never seen)."""
        store = self._by_label.get(label)
        return [] if store is None else store.as_instances(label)  # appended in id order

    def labels(self) -> list[str]:
        """Labels seen so far, sorted."""
        return sorted(self._by_label)

    def __len__(self) -> int:
        return sum(store.count for store in self._by_label.values())

    def to_columns(self) -> dict[str, np.ndarray]:
        """Every instance as plain arrays (no objects), in id order: what a saved map holds."""
        every = self.instances()
        return {"labels": np.array([i.label for i in every], dtype=np.str_),
                "ids": np.array([i.id for i in every], dtype=np.int64),
                "x_m": np.array([i.x_m for i in every], dtype=float),
                "y_m": np.array([i.y_m for i in every], dtype=float),
                "sightings": np.array([i.sightings for i in every], dtype=np.int64),
                "last_seen_step": np.array([i.last_seen_step for i in every], dtype=np.int64),
                "max_confidence": np.array([i.max_confidence for i in every], dtype=float),
                "next_id": np.array([self._next_id], dtype=np.int64)}

    @classmethod
    def from_columns(cls, columns: dict[str, np.ndarray], merge_radius_m: float) -> "InstanceMap":
        """The map ``to_columns`` wrote; raises MappingInputError when the columns do not fit together."""
        restored = cls(merge_radius_m)
        n = len(columns["labels"])
        if any(np.shape(columns[name]) != (n,) for name in _SAVED_COLUMNS):
            raise MappingInputError("saved instance columns differ in length")
        for k in np.argsort(columns["ids"], kind="stable"):  # per label in id order, as update appends them
            store = restored._by_label.setdefault(str(columns["labels"][k]), _LabelInstances())
            store.append(int(columns["ids"][k]), float(columns["x_m"][k]), float(columns["y_m"][k]),
                         float(columns["max_confidence"][k]), int(columns["last_seen_step"][k]))
            store.sightings[store.count - 1] = int(columns["sightings"][k])
        restored._next_id = max(int(columns["next_id"][0]), int(columns["ids"].max(initial=0)) + 1)
        return restored


class SemanticGrid:
    """Per-cell label index of the last detection stamped there (int16, NO_LABEL = -1 for none)."""

    def __init__(self, spec: GridSpec, labels: Sequence[str]) -> None:
        labels = tuple(labels)
        if len(set(labels)) != len(labels):
            raise MappingInputError(f"semantic grid labels must be unique, got {labels}")
        if len(labels) > np.iinfo(np.int16).max:
            raise MappingInputError(f"at most {np.iinfo(np.int16).max} labels fit an int16 grid, got {len(labels)}")
        self.spec = spec
        self.labels = labels
        self._index = {label: i for i, label in enumerate(labels)}
        self.cells = np.full(spec.shape, NO_LABEL, dtype=np.int16)

    def label_index(self, label: str) -> int:
        try:
            return self._index[label]
        except KeyError:
            raise UnknownLabelError(f"label {label!r} is not one of the semantic grid's {len(self.labels)} "
                                    "labels") from None

    def stamp(self, label: str, x_m: float, y_m: float, radius_m: float) -> None:
        """Write ``label`` into the cells whose centres lie within ``radius_m`` of (x, y).

        The cell containing (x, y) is always stamped, so a radius below one cell still marks
        the detection. Cells off the grid are ignored.
        """
        index = self.label_index(label)
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(radius_m) and radius_m >= 0.0):
            raise InvalidDetectionError(f"stamp needs a finite position and radius >= 0, got ({x_m}, {y_m}, "
                                        f"{radius_m})")
        spec = self.spec
        reach = int(math.ceil(radius_m / spec.cell_m)) + 1
        row_c, col_c = (int(v) for v in spec.world_to_cell(x_m, y_m))
        rows = np.arange(max(row_c - reach, 0), min(row_c + reach + 1, spec.rows))
        cols = np.arange(max(col_c - reach, 0), min(col_c + reach + 1, spec.cols))
        if rows.size and cols.size:
            x, y = spec.cell_to_world(rows[:, None], cols[None, :])
            inside = (x - x_m) ** 2 + (y - y_m) ** 2 <= radius_m**2
            self.cells[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1][inside] = index
        if spec.contains(row_c, col_c):
            self.cells[row_c, col_c] = index

    def mask_of(self, label: str) -> np.ndarray:
        """Boolean [rows, cols] mask of the cells holding ``label``."""
        return self.cells == self.label_index(label)
