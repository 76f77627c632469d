"""The planner's fallbacks when its inflated map leaves no way (services/planner/fields.py, through the shell)."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.service import EpisodePlan, PlannerService
from shared.config import PlannerSettings
from shared.geometry import FREE, OCCUPIED, GridSpec, Pose2D

CELL_M = 0.05


def _wall_with_a_gap(gap_cells: int) -> tuple[np.ndarray, GridSpec]:
    occupancy = np.full((60, 100), FREE, dtype=np.uint8)
    occupancy[:, 50] = OCCUPIED
    occupancy[30 - gap_cells // 2:30 - gap_cells // 2 + gap_cells, 50] = FREE
    return occupancy, GridSpec(0.0, 0.0, CELL_M, 60, 100)


@pytest.fixture()
def planner() -> PlannerService:
    service = PlannerService(PlannerSettings())
    service.plan = EpisodePlan("e1")
    return service


def test_the_tight_map_opens_a_gap_the_robot_fits_through_but_the_safety_margin_closes(planner):
    occupancy, spec = _wall_with_a_gap(8)  # 0.40 m for a 0.36 m robot; radius + margin need 0.46 m
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    inflated = planner._distance_field(occupancy, spec, pose, (0, 0))
    tight = planner._distance_field(occupancy, spec, pose, (0, 0), tight=True)
    assert np.isinf(inflated.distance_at(30, 80))
    assert np.isfinite(tight.distance_at(30, 80))


def test_the_tight_map_still_closes_a_gap_narrower_than_the_robot(planner):
    occupancy, spec = _wall_with_a_gap(6)  # 0.30 m
    pose = Pose2D(*spec.cell_to_world(30, 20), 0.0)
    assert np.isinf(planner._distance_field(occupancy, spec, pose, (0, 0), tight=True).distance_at(30, 80))
