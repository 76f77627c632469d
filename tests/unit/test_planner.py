"""The planner's fallbacks when its inflated map leaves no way (services/planner/fields.py)."""

from __future__ import annotations

import numpy as np

from services.planner.decision import DecisionParams
from services.planner.fields import DistanceField, distance_field
from shared.config import PlannerSettings
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D

CELL_M = 0.05


def _wall_with_a_gap(gap_cells: int) -> tuple[np.ndarray, GridSpec]:
    occupancy = np.full((60, 100), FREE, dtype=np.uint8)
    occupancy[:, 50] = OCCUPIED
    occupancy[30 - gap_cells // 2:30 - gap_cells // 2 + gap_cells, 50] = FREE
    return occupancy, GridSpec(0.0, 0.0, CELL_M, 60, 100)


def _field(occupancy: np.ndarray, spec: GridSpec, pose: Pose2D, tight: bool = False) -> DistanceField:
    """The distance field the planner builds with its default settings and no collision patches."""
    inflation = DecisionParams.from_settings(PlannerSettings()).inflation
    return distance_field(occupancy, spec, pose, (0, 0), set(), inflation, tight=tight)


def test_the_tight_map_opens_a_gap_the_robot_fits_through_but_the_safety_margin_closes():
    occupancy, spec = _wall_with_a_gap(8)  # 0.40 m for a 0.36 m robot; radius + margin need 0.46 m
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    inflated = _field(occupancy, spec, pose)
    tight = _field(occupancy, spec, pose, tight=True)
    assert np.isinf(inflated.distance_at(30, 80))
    assert np.isfinite(tight.distance_at(30, 80))


def test_the_tight_map_still_closes_a_gap_narrower_than_the_robot():
    occupancy, spec = _wall_with_a_gap(6)  # 0.30 m
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    assert np.isinf(_field(occupancy, spec, pose, tight=True).distance_at(30, 80))
